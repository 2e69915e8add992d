"""The write path of marks: rule checks reuse the rebuilt trajectory, and mark writes take turns in a few
threads, first come first served."""
from __future__ import annotations

import asyncio
import threading
import time

import httpx
import numpy as np
import pytest
from api_support import World
from sqlalchemy import event

from iters.api.checks import MarkedSteps, RuleCheckCache
from iters.api.routers import marks as marks_router
from iters.core.envs import get_task

API = "/api/v1"


def _setup(world: World, T: int = 10) -> tuple[int, list[dict]]:
    run = world.create_run(l=4)
    world.worker_summary(run["id"], 1, m=2, T=T)
    return run["id"], world.trajectories(run["id"])


def _mark(world: World, run_id: int, traj_id: int, start: int, end: int, explanation: dict):
    return world.client.post(f"{API}/runs/{run_id}/iterations/1/marks",
                             json={"trajectory_id": traj_id, "start_step": start, "end_step": end,
                                   "explanation": explanation})


def test_the_cache_loads_each_trajectory_once_and_forgets_the_oldest() -> None:
    cache = RuleCheckCache(max_trajectories=2)
    loads: list[int] = []

    def loader(i: int):
        def load() -> MarkedSteps:
            loads.append(i)
            return MarkedSteps(np.zeros((2, 1), np.float32), np.zeros(1, np.int64))
        return load

    for i in (1, 2, 1, 3, 1, 2):
        cache.steps(i, loader(i))
    assert loads == [1, 2, 3, 2]  # 1 was used again before 3 came, so 2 was the oldest


def test_what_the_loader_raises_is_not_cached() -> None:
    cache = RuleCheckCache()

    def missing() -> MarkedSteps:
        raise LookupError(7)

    with pytest.raises(LookupError):
        cache.steps(7, missing)
    found = MarkedSteps(np.ones((2, 1), np.float32), np.zeros(1, np.int64))
    assert cache.steps(7, lambda: found) is found


def test_the_codec_is_built_once_per_environment_and_l() -> None:
    cache = RuleCheckCache()
    task = get_task("gridworld")
    assert cache.codec(task, 4) is cache.codec(task, 4)
    assert cache.codec(task, 5).l == 5 and cache.codec(task, 5) is not cache.codec(task, 4)


def test_rule_marks_on_one_trajectory_read_its_steps_once(world: World) -> None:
    run_id, trajs = _setup(world)
    reads: list[str] = []

    def count(_conn, _cursor, statement: str, *_args) -> None:
        if statement.lstrip().upper().startswith("SELECT") and "trajectories.steps" in statement:
            reads.append(statement)

    event.listen(world.engine, "before_cursor_execute", count)
    try:
        assert _mark(world, run_id, trajs[0]["id"], 1, 1, {"kind": "rule", "rule": "COUNT(action > 0) >= 1"}
                     ).status_code == 201
        bad = _mark(world, run_id, trajs[0]["id"], 0, 0, {"kind": "rule", "rule": "COUNT(action > 0) >= 1"})
        assert bad.status_code == 422 and "does not hold" in bad.json()["detail"]  # step 0 is "forward" (0)
        assert _mark(world, run_id, trajs[0]["id"], 2, 3, {"kind": "rule", "rule": "COUNT(action == 0) >= 1"}
                     ).status_code == 201
        assert _mark(world, run_id, trajs[1]["id"], 1, 1, {"kind": "rule", "rule": "COUNT(action > 0) >= 1"}
                     ).status_code == 201
    finally:
        event.remove(world.engine, "before_cursor_execute", count)
    assert len(reads) == 2  # one per trajectory, however many rules are checked on it


def test_mark_writes_take_turns_in_the_configured_threads(db_url: str, monkeypatch) -> None:
    world = World(db_url, mark_write_threads=2)
    try:
        run_id, trajs = _setup(world, T=40)
        lock = threading.Lock()
        running, most, threads = [0], [0], set()
        write = marks_router._add_mark

        def slow_write(*args, **kwargs):
            with lock:
                running[0] += 1
                most[0] = max(most[0], running[0])
                threads.add(threading.get_ident())
            time.sleep(0.02)
            try:
                return write(*args, **kwargs)
            finally:
                with lock:
                    running[0] -= 1

        monkeypatch.setattr(marks_router, "_add_mark", slow_write)

        async def send_all() -> list[int]:
            transport = httpx.ASGITransport(app=world.app)
            async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
                answers = await asyncio.gather(*(
                    client.post(f"{API}/runs/{run_id}/iterations/1/marks",
                                json={"trajectory_id": trajs[0]["id"], "start_step": i, "end_step": i,
                                      "explanation": {"kind": "action"}})
                    for i in range(12)))
            return [a.status_code for a in answers]

        assert asyncio.run(send_all()) == [201] * 12
        assert most[0] == 2  # never more than mark_write_threads at once, and both in use
        assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 12
    finally:
        world.close()
