"""REST client + API + Redis + a real worker process, with fake core steps (fast wiring check)."""
from __future__ import annotations

from pathlib import Path

import pytest

from iters.client.rest import ItersClient
from iters.client.simulate import simulate_run

from .harness import ApiServer, Worker, flush_redis_db, worker_env

REDIS = "redis://127.0.0.1:6379/5"
pytestmark = pytest.mark.redis


def test_simulate_over_rest_with_fake_core(store, tmp_path: Path):
    db_url, _ = store
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, tmp_path / "artifacts")
    w = Worker(worker_env(db_url, REDIS, tmp_path / "artifacts", ITERS_STEPS="fakes:FakeSteps"), "fake", tmp_path)
    try:
        with ItersClient(api.url) as c:
            run = c.create_run("gridworld", k=300, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0)
            res = simulate_run(c, run["id"], timeout_s=60, poll_s=0.2)
            assert res.final_status == "done" and res.iterations == [1, 2]
            assert res.marks_posted == {1: 1, 2: 1}
            its = c.iterations(run["id"])
            assert [it["status"] for it in its] == ["done", "done"]
            marks = c.marks(run["id"], 1)
            assert len(marks) == 1 and marks[0]["explanation"] == {"kind": "action"}
    finally:
        w.stop()
        api.stop()
