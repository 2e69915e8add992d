"""``GET /healthz``: liveness and database reachability (no token needed)."""
from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter
from sqlalchemy import text

from iters.api.deps import State
from iters.api.schemas import Health

router = APIRouter(tags=["health"])

try:
    VERSION = version("iters-studio")
except PackageNotFoundError:  # pragma: no cover - source checkout without install
    VERSION = "0"


@router.get("/healthz", response_model=Health)
def healthz(state: State) -> Health:
    try:
        with state.read_sessions() as session:
            session.execute(text("SELECT 1"))
        ok = True
    except Exception:
        ok = False
    return Health(status="ok" if ok else "degraded", database=ok, version=VERSION)
