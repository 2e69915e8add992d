"""Shared fixtures of the worker tests: a migrated store, fake core steps, worker settings."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from iters.store.db import make_engine, make_session_factory
from iters.store.migrate import upgrade_db
from iters.store.runs import create_run
from iters.store.users import ensure_local_user
from iters_worker.config import WorkerSettings

from .fakes import FakeSteps  # noqa: F401  (re-exported for the tests)


@pytest.fixture
def store(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'iters.db'}"
    upgrade_db(url)
    engine = make_engine(url)
    yield url, make_session_factory(engine)
    engine.dispose()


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
