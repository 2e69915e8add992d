"""``GET /envs``: the environments, their features, actions, defaults and explanation kinds."""
from __future__ import annotations

from fastapi import APIRouter

from iters.api.deps import State, UserDep
from iters.api.errors import responses
from iters.api.routers.common import env_out
from iters.api.schemas import EnvOut

router = APIRouter(tags=["environments"])


@router.get("/envs", response_model=list[EnvOut], responses=responses())
def list_envs(state: State, _user: UserDep) -> list[EnvOut]:
    """Every environment the server offers, with what a run form and a marking UI need."""
    return [env_out(t) for t in state.catalog.list_tasks()]
