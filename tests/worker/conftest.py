"""Shared fixtures of the worker tests: a migrated store, fake core steps, worker settings."""
from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any

import pytest

from iters.store.db import make_engine, make_session_factory
from iters.store.migrate import upgrade_db
from iters.store.runs import create_run
from iters.store.users import ensure_local_user
from iters_worker.config import WorkerSettings

from .fakes import FakeSteps  # noqa: F401  (re-exported for the tests)


PG_ADMIN_URL = os.environ.get("ITERS_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")


@pytest.fixture
def store(tmp_path: Path):
    """A migrated SQLite store: (url, session factory)."""
    url = f"sqlite:///{tmp_path / 'iters.db'}"
    upgrade_db(url)
    engine = make_engine(url)
    yield url, make_session_factory(engine)
    engine.dispose()


@pytest.fixture
def pg_store():
    """A fresh database on the real PostgreSQL server: (url, session factory)."""
    from sqlalchemy import create_engine, text

    name = f"iters_worker_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    try:
        admin = create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3})
        with admin.connect() as c:
            c.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as exc:  # pragma: no cover - no server
        pytest.skip(f"PostgreSQL not available: {exc}")
    url = PG_ADMIN_URL.rsplit("/", 1)[0] + f"/{name}"
    upgrade_db(url)
    engine = make_engine(url)
    yield url, make_session_factory(engine)
    engine.dispose()
    with admin.connect() as c:
        c.execute(text(f"SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{name}' "
                       "AND pid <> pg_backend_pid()"))
        c.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
    admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def any_store(request: pytest.FixtureRequest):
    """The pipeline tests run on SQLite and on PostgreSQL."""
    return request.getfixturevalue("store" if request.param == "sqlite" else "pg_store")


@pytest.fixture
def settings(tmp_path: Path) -> WorkerSettings:
    return WorkerSettings(artifacts_dir=tmp_path / "artifacts", heartbeat_s=0.2, stale_after_s=2.0,
                          max_attempts=3, progress_interval_s=0.0)


def new_run(factory, **kw: Any) -> int:
    params = dict(env="gridworld", k=300, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0)
    params.update(kw)
    with factory() as s:
        user = ensure_local_user(s)
        run = create_run(s, user.id, **params)
        s.commit()
        return run.id
