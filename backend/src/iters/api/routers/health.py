"""``GET /healthz``: liveness, database and broker reachability (no token needed); 503 when one is down."""
from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter, Response
from sqlalchemy import text

from iters.api.deps import State
from iters.api.schemas import Health

router = APIRouter(tags=["health"])

try:
    VERSION = version("iters-studio")
except PackageNotFoundError:  # pragma: no cover - source checkout without install
    VERSION = "0"


@router.get("/healthz", response_model=Health,
            responses={503: {"model": Health, "description": "the database or the broker does not answer"}})
def healthz(state: State, response: Response) -> Health:
    """``ok``, or 503 ``degraded`` with what is down (``database``, ``broker``)."""
    try:
        with state.read_sessions() as session:
            session.execute(text("SELECT 1"))
        database = True
    except Exception:
        database = False
    ping = getattr(state.queue, "ping", None)
    try:
        broker = bool(ping()) if callable(ping) else None
    except Exception:
        broker = False
    down = [name for name, up in (("database", database), ("broker", broker)) if up is False]
    if down:
        response.status_code = 503
    return Health(status="degraded" if down else "ok", database=database, broker=broker, down=down,
                  version=VERSION)
