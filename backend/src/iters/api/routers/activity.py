"""What a run is doing while one waits (``GET /runs/{id}/activity``) and how fast this machine's
workers train an environment (``GET /envs/{name}/speed``), for the new-run form's estimate."""
from __future__ import annotations

from dataclasses import asdict
from typing import Annotated

from fastapi import APIRouter, Path

from iters.api.deps import ReadSession, State, UserDep
from iters.api.errors import not_found, responses
from iters.api.routers.common import RunId, owned_run
from iters.api.schemas import ActivityOut, EnvSpeedOut
from iters.store import activity as activity_repo

router = APIRouter(tags=["activity"])
EnvName = Annotated[str, Path(min_length=1, max_length=100, description="environment name")]


@router.get("/runs/{run_id}/activity", response_model=ActivityOut, responses=responses())
def run_activity(run_id: RunId, session: ReadSession, user: UserDep) -> ActivityOut:
    """The phase the run is in with its progress figure and time left, or its place in the queue."""
    run = owned_run(session, run_id, user.id)
    return ActivityOut(**asdict(activity_repo.run_activity(session, run)))


@router.get("/envs/{env}/speed", response_model=EnvSpeedOut, responses=responses())
def env_speed(env: EnvName, state: State, session: ReadSession, _user: UserDep) -> EnvSpeedOut:
    """Training steps per second and the other phases' mean times, measured on this machine's finished
    chunks of the environment (null before a first one)."""
    if state.catalog.get_task(env) is None:
        raise not_found(f"environment {env!r}")
    return EnvSpeedOut(env=env, **asdict(activity_repo.measured_speed(session, env)))
