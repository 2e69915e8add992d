"""Shared fixtures of the worker tests: a migrated store, fake core steps, worker settings."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pytest

from iters.core.envs.registry import get_task
from iters.core.spec import MarkSpec, Trajectory
from iters.store.db import make_engine, make_session_factory
from iters.store.migrate import upgrade_db
from iters.store.models import Run
from iters.store.runs import create_run
from iters.store.users import ensure_local_user
from iters_worker.config import WorkerSettings


class FakeSteps:
    """Stands in for iters.core.loop: records calls, makes GridWorld-shaped trajectories, no torch."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, int]] = []
        self.fail_next: dict[str, int] = {}
        self.on_train: Callable[[int], None] | None = None

    def _maybe_fail(self, what: str) -> None:
        if self.fail_next.get(what, 0) > 0:
            self.fail_next[what] -= 1
            raise RuntimeError(f"injected {what} failure")

    def task(self, env: str) -> Any:
        return get_task(env)

    def make_config(self, run: Run, workdir: Path) -> dict:
        return {"run": run.id, "k": run.k, "m": run.m, "workdir": workdir}

    def init_run(self, cfg: dict) -> None:
        self.calls.append(("init", 0))

    def baselines(self, cfg: dict, cache_dir: Path) -> dict[str, dict]:
        self.calls.append(("baselines", 0))
        return {"m_env": {"env_return": -51.0}, "m_true": {"true_return": -5.5}}

    def train_chunk(self, cfg: dict, i: int, progress_cb: Callable[..., Any]) -> None:
        self._maybe_fail("train")
        if self.on_train:
            self.on_train(i)
        for done in range(0, cfg["k"] + 1, 100):
            progress_cb(done, cfg["k"])
        self.calls.append(("train", i))

    def summarize(self, cfg: dict, i: int) -> list[Trajectory]:
        rng = np.random.default_rng(i)
        out = []
        for _ in range(cfg["m"]):
            T = 8
            states = rng.integers(0, 5, size=(T + 1, 5)).astype(np.float32)
            states[:, 4] = rng.integers(0, 4, size=T + 1)
            actions = np.ones(T, dtype=np.int64)  # all turns: the GridWorld user marks 4 of them
            r = -np.zeros(T)
            out.append(Trajectory(states, actions, r, -np.ones(T), r, frames=[{}] * (T + 1)))
        return out

    def evaluate(self, cfg: dict, i: int) -> dict:
        return {"env_return": -10.0 + i, "true_return": -20.0 + i}

    def make_marks(self, trajs: Sequence[Trajectory], specs: Sequence[MarkSpec]) -> list:
        return [(trajs[s.trajectory], s.start, s.end, s.explanation) for s in specs]

    def apply_feedback(self, cfg: dict, i: int, marks: list) -> dict:
        self._maybe_fail("feedback")
        self.calls.append(("feedback", i))
        return {"buffer_size": 100 * (len(marks) + 1), "rs_loss": 0.5, "new_marks": len(marks)}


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
