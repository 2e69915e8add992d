"""The worker's engine and session factory, created lazily once per process.

Celery's prefork pool forks children from the parent; a pooled connection inherited over ``fork`` must
never be used by two processes, so :func:`dispose_engine` runs in every child (``worker_process_init``).
"""
from __future__ import annotations

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from iters.store.db import dispose, make_engine, make_session_factory

_engine: Engine | None = None
_factory: sessionmaker[Session] | None = None


def session_factory() -> sessionmaker[Session]:
    global _engine, _factory
    if _factory is None:
        from iters_worker.config import get_worker_settings

        _engine = make_engine(get_worker_settings().database_url)
        _factory = make_session_factory(_engine)
    return _factory


def dispose_engine() -> None:
    """Drop the connections inherited from the parent (keeps the engine usable in this process)."""
    if _engine is not None:
        dispose(_engine)
