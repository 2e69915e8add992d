"""Helpers of the API tests: a recording queue and a World (the real app + store access)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy import create_engine

from iters.api.app import create_app
from iters.core.spec import Trajectory
from iters.settings import Settings
from iters.store import iterations as it_repo
from iters.store import users as users_repo
from iters.store.db import make_engine, make_session_factory

PG_ADMIN_URL = os.environ.get("ITERS_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")


@dataclass
class RecordingQueue:
    """A fake task queue that records what the API enqueued (optionally failing)."""

    calls: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    fail: bool = False

    def enqueue(self, task: str, **kwargs: Any) -> None:
        if self.fail:
            raise ConnectionError("broker unreachable (test)")
        self.calls.append((task, kwargs))

    def named(self, task: str) -> list[dict[str, Any]]:
        return [kw for t, kw in self.calls if t == task]


def _pg_available() -> bool:
    try:
        eng = create_engine(PG_ADMIN_URL, connect_args={"connect_timeout": 2})
        with eng.connect():
            pass
        eng.dispose()
        return True
    except Exception:
        return False


class World:
    """The app under test plus direct store access to play the worker's part."""

    def __init__(self, url: str, auth_required: bool = False, **settings: Any) -> None:
        self.settings = Settings(**{"database_url": url, "auth_required": auth_required,
                                    "secret_key": "test-secret-123456", "max_body_bytes": 200_000, **settings})
        self.queue = RecordingQueue()
        self.engine = make_engine(url)
        self.app = create_app(self.settings, self.queue, engine=self.engine, events_poll_s=0.05)
        self.sessions = make_session_factory(self.engine)
        self.client = TestClient(self.app, raise_server_exceptions=False)

    def new_user(self, name: str) -> dict[str, str]:
        """A user with a token; returns the Authorization header."""
        with self.sessions() as s:
            _, token = users_repo.create_user(s, name, self.settings.secret_key)
            s.commit()
        return {"Authorization": f"Bearer {token}"}

    def create_run(self, headers: dict[str, str] | None = None, **params: Any) -> dict[str, Any]:
        body = {"env": "gridworld", "k": 100, "n": 3, "m": 2, "l": 4, "p": 10, "lmbda": 0.1, **params}
        r = self.client.post("/api/v1/runs", json=body, headers=headers or {})
        assert r.status_code == 201, r.text
        return r.json()

    def worker_summary(self, run_id: int, index: int = 1, m: int = 2, T: int = 10,
                       status: str = "awaiting_feedback") -> None:
        """What the worker does after a chunk: save m trajectories of T steps, set the status."""
        rng = np.random.default_rng(index)
        trajs = []
        for _ in range(m):
            states = rng.integers(0, 5, size=(T + 1, 5)).astype(np.float32)
            actions = (np.arange(T) % 2).astype(np.int64)  # forward, turn, forward, ...
            trajs.append(Trajectory(states=states, actions=actions, env_rewards=-np.ones(T),
                                    true_rewards=-np.ones(T), train_rewards=-np.ones(T),
                                    frames=[{"agent": [int(s[0]), int(s[1])]} for s in states]))
        with self.sessions() as s:
            it_repo.ensure_iteration(s, run_id, index)
            it_repo.set_iteration_status(s, run_id, index, "training")
            it_repo.save_summary(s, run_id, index, trajs)
            it_repo.record_metrics(s, run_id, index, {"env_return": -10.0, "true_return": -10.0, "goal": 0.0})
            it_repo.set_iteration_status(s, run_id, index, status)

    def trajectories(self, run_id: int, index: int = 1, headers: dict[str, str] | None = None) -> list[dict]:
        r = self.client.get(f"/api/v1/runs/{run_id}/iterations/{index}/trajectories", headers=headers or {})
        assert r.status_code == 200, r.text
        return r.json()["items"]

    def close(self) -> None:
        self.client.close()
        self.engine.dispose()




def inventory_summary(world: World, run_id: int, actions: list[list[int]], index: int = 1) -> None:
    """Save Inventory trajectories with the given daily actions (0 = buy nothing) as iteration ``index``'s
    summary, awaiting feedback."""
    trajs = []
    for acts in actions:
        T = len(acts)
        stock = np.clip(np.arange(T + 1) * 3 % 50, 0, 50).astype(np.float32)[:, None]
        trajs.append(Trajectory(states=stock, actions=np.asarray(acts, dtype=np.int64), env_rewards=np.zeros(T),
                                true_rewards=np.zeros(T), train_rewards=np.zeros(T),
                                frames=[{"day": d} for d in range(T + 1)]))
    with world.sessions() as s:
        it_repo.ensure_iteration(s, run_id, index)
        it_repo.set_iteration_status(s, run_id, index, "training")
        it_repo.save_summary(s, run_id, index, trajs)
        it_repo.set_iteration_status(s, run_id, index, "awaiting_feedback")
