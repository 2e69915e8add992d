"""Fault injection with real Celery workers (fake core, tiny k; the real core for a chunk resumed from its
mid-chunk checkpoint): a worker SIGKILLed mid-chunk and mid-shaping, a prefork pool child SIGKILLed
mid-chunk, the broker killed at the end of a phase, PostgreSQL stopped mid-chunk and started again, and a
mark the core cannot use. Checks: no lost marks, no phase done twice, the run goes on within seconds, a
person's input never fails a run."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import httpx
import pytest

from iters.client.rest import ItersClient
from iters.store import iterations as its
from iters.store.marks import add_mark
from iters.store.db import make_engine, make_session_factory
from iters.store.models import Mark, Run, utcnow

from .harness import (ApiServer, PostgresServer, RedisServer, Worker, fake_calls, progressed_since, wait_until,
                      worker_env)

pytestmark = pytest.mark.redis
RECOVERY_TARGET_S = 60.0


def _iteration(factory, run_id: int, index: int):
    with factory() as s:
        return its.get_iteration(s, run_id, index)


def test_workers_killed_mid_chunk_then_mid_shaping(pg_store, tmp_path: Path):
    """One iteration, two deaths: the worker training chunk 1 is SIGKILLed, the next one takes the chunk
    over and is SIGKILLed while applying the feedback; a third applies it (all marks, once) and trains
    chunk 2, each time well within the recovery target (a throttle per iteration waited 10 minutes)."""
    db_url, factory = pg_store
    art, calls = tmp_path / "artifacts", tmp_path / "calls.log"
    redis = RedisServer(tmp_path)
    base = dict(ITERS_STEPS="fakes:FakeSteps", FAKE_CALL_LOG=calls, ITERS_REQUEUE_AFTER_S=600)
    api = ApiServer(db_url, redis.url, art)
    a = Worker(worker_env(db_url, redis.url, art, FAKE_TRAIN_S=120, **base), "a-slow-chunk", tmp_path)
    b = c_ = None
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", k=3000, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0)["id"]
            wait_until(lambda: (it := _iteration(factory, rid, 1)) is not None and it.steps_done > 0, 30,
                       "a to train chunk 1", poll=0.05, workers=[a])
            b = Worker(worker_env(db_url, redis.url, art, FAKE_FEEDBACK_S=120, **base), "b-slow-feedback",
                       tmp_path)
            time.sleep(3)  # b is up (its startup sweep ran) while a still trains: no takeover
            assert _iteration(factory, rid, 1).claimed_by.endswith(f":{a.proc.pid}")
            a.kill()
            t_kill = time.monotonic()
            c.wait_for(rid, ["awaiting_feedback"], timeout_s=RECOVERY_TARGET_S, poll_s=0.1)
            chunk_recovered_s = time.monotonic() - t_kill
            trajs = c.trajectories(rid, 1)
            posted = [c.add_mark(rid, 1, trajs[r]["id"], 0, 3, {"kind": "action"})["id"] for r in range(3)]
            c.submit(rid, 1)
            wait_until(lambda: (it := _iteration(factory, rid, 1)).claim_phase == "feedback" and it.claimed_by,
                       20, "b to claim the feedback", workers=[b])
            c_ = Worker(worker_env(db_url, redis.url, art, **base), "c-rescuer", tmp_path)
            time.sleep(3)
            assert _iteration(factory, rid, 1).claimed_by.endswith(f":{b.proc.pid}")
            assert ("feedback", 1) not in fake_calls(calls)
            b.kill()
            t_kill = time.monotonic()
            wait_until(lambda: (it := _iteration(factory, rid, 2)) is not None and it.steps_done > 0,
                       RECOVERY_TARGET_S, "chunk 2 to make progress after the second kill", poll=0.1,
                       workers=[c_])
            feedback_recovered_s = time.monotonic() - t_kill
            c.wait_for(rid, ["awaiting_feedback"], after=1, timeout_s=30, poll_s=0.1)
        with factory() as s:
            assert s.get(Run, rid).status == "awaiting_feedback"
            it1 = its.get_iteration(s, rid, 1)
            assert it1.status == "done" and it1.metrics["feedback"]["marks"] == 3  # no mark lost
            assert [m.id for m in its.marks_for_iteration(s, rid, 1)] == posted
            assert {s.get(Mark, m).status for m in posted} == {"applied"}
            claims = {ph: [x["worker"] for x in it1.claims if x["phase"] == ph] for ph in ("train", "feedback")}
            assert len(claims["train"]) == 2 and len(set(claims["train"])) == 2  # a's, then b's
            assert len(claims["feedback"]) == 2 and len(set(claims["feedback"])) == 2  # b's, then c's
            it2 = its.get_iteration(s, rid, 2)
            assert len([x for x in it2.claims if x["phase"] == "train"]) == 1
        # no double training: each chunk and the feedback finished exactly once
        assert sorted(fake_calls(calls)) == [("feedback", 1), ("train", 1), ("train", 2)]
        assert chunk_recovered_s < RECOVERY_TARGET_S and feedback_recovered_s < RECOVERY_TARGET_S
        print(f"\nchunk 1 done {chunk_recovered_s:.1f}s after the first SIGKILL, "
              f"chunk 2 progressed {feedback_recovered_s:.1f}s after the second")
    finally:
        for w in (a, b):
            if w is not None:
                w.kill()
        if c_ is not None:
            c_.stop()
        api.stop()
        redis.stop()


def _marks_then_chunk_2(c: ItersClient, factory, rid: int, workers: list[Worker]) -> list[int]:
    """Iteration 1 awaits feedback; three marks are posted and submitted; chunk 2 reports progress.
    Returns the marks' ids."""
    c.wait_for(rid, ["awaiting_feedback"], timeout_s=60, poll_s=0.1)
    trajs = c.trajectories(rid, 1)
    posted = [c.add_mark(rid, 1, trajs[r]["id"], 0, 3, {"kind": "action"})["id"] for r in range(3)]
    c.submit(rid, 1)
    wait_until(lambda: (it := _iteration(factory, rid, 2)) is not None and it.steps_done > 0, 60,
               "chunk 2 to start", poll=0.05, workers=workers)
    return posted


def _finish_and_check(c: ItersClient, factory, rid: int, posted: list[int], calls: Path,
                      workers: list[Worker]) -> None:
    """Chunk 2 awaits feedback, is submitted, the run ends done: every mark of iteration 1 applied once,
    each phase finished once."""
    c.wait_for(rid, ["awaiting_feedback"], after=1, timeout_s=60, poll_s=0.1)
    c.submit(rid, 2)
    wait_until(lambda: c.run(rid)["status"] in ("done", "failed"), 60, "the run to finish", workers=workers)
    with factory() as s:
        assert s.get(Run, rid).status == "done", s.get(Run, rid).error
        it1 = its.get_iteration(s, rid, 1)
        assert it1.metrics["feedback"]["marks"] == 3
        assert [m.id for m in its.marks_for_iteration(s, rid, 1)] == posted
        assert {s.get(Mark, m).status for m in posted} == {"applied"}
    assert sorted(fake_calls(calls)) == [("feedback", 1), ("feedback", 2), ("train", 1), ("train", 2)]


def test_a_pool_child_killed_mid_chunk(store, tmp_path: Path):
    """A prefork worker's pool child is SIGKILLed while it trains chunk 2: the worker forks a new child,
    and the chunk is taken over (the dead child's claim goes stale, the sweep re-enqueues it) and trains
    again within the recovery target; only the killed attempt is counted twice."""
    db_url, factory = store
    art, calls = tmp_path / "artifacts", tmp_path / "calls.log"
    redis = RedisServer(tmp_path)
    api = ApiServer(db_url, redis.url, art)
    w = Worker(worker_env(db_url, redis.url, art, ITERS_STEPS="fakes:FakeSteps", FAKE_CALL_LOG=calls,
                          FAKE_TRAIN_S=6), "prefork", tmp_path, pool="prefork")
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", k=3000, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0)["id"]
            posted = _marks_then_chunk_2(c, factory, rid, [w])
            holder = _iteration(factory, rid, 2).claimed_by
            child = int(holder.rsplit(":", 1)[1])
            assert child != w.proc.pid and child in w.pool_children()
            os.kill(child, signal.SIGKILL)
            t_kill, since = time.monotonic(), utcnow()
            wait_until(lambda: [p for p in w.pool_children() if p != child], 30, "a new pool child", workers=[w])
            wait_until(lambda: progressed_since(factory, rid, 2, since)
                       and _iteration(factory, rid, 2).claimed_by not in (None, holder),
                       RECOVERY_TARGET_S, "chunk 2 to train again after the pool child died", poll=0.1,
                       workers=[w])
            recovered_s = time.monotonic() - t_kill
            _finish_and_check(c, factory, rid, posted, calls, [w])
        with factory() as s:
            trains = [x["worker"] for x in its.get_iteration(s, rid, 2).claims if x["phase"] == "train"]
            assert len(trains) == 2 and trains[0] == holder and trains[1] != holder
        assert recovered_s < RECOVERY_TARGET_S
        print(f"\nchunk 2 trained again {recovered_s:.1f}s after its pool child was killed")
    finally:
        w.stop()
        api.stop()
        redis.stop()


def test_postgres_stopped_mid_chunk_then_started(tmp_path: Path):
    """PostgreSQL stops as in a crash while chunk 2 trains and stays down for several heartbeats (the
    worker's progress writes, heartbeats and sweeps fail; the API answers 503 on a read); once it is back
    the chunk trains again within the recovery target, the marks posted before are applied once, no phase
    is done twice and the run ends done."""
    pg = PostgresServer(tmp_path)
    engine = make_engine(pg.url)
    factory = make_session_factory(engine)
    art, calls = tmp_path / "artifacts", tmp_path / "calls.log"
    redis = RedisServer(tmp_path)
    api = ApiServer(pg.url, redis.url, art)
    w = Worker(worker_env(pg.url, redis.url, art, ITERS_STEPS="fakes:FakeSteps", FAKE_CALL_LOG=calls,
                          FAKE_TRAIN_S=6), "w", tmp_path)
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", k=3000, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0)["id"]
            posted = _marks_then_chunk_2(c, factory, rid, [w])
            pg.stop()
            t_down = time.monotonic()
            r = httpx.get(f"{api.url}/api/v1/runs/{rid}", timeout=30)
            assert r.status_code == 503 and r.json()["code"] == "db_unavailable", r.text
            time.sleep(max(0.0, 6.0 - (time.monotonic() - t_down)))  # > 10 heartbeats, > stale_after_s
            pg.start()
            t_up, since = time.monotonic(), utcnow()
            wait_until(lambda: progressed_since(factory, rid, 2, since), RECOVERY_TARGET_S,
                       "chunk 2 to train again after PostgreSQL came back", poll=0.1, workers=[w])
            recovered_s = time.monotonic() - t_up
            assert c.run(rid)["status"] in ("running", "awaiting_feedback")
            _finish_and_check(c, factory, rid, posted, calls, [w])
        with factory() as s:
            assert len([x for x in its.get_iteration(s, rid, 2).claims if x["phase"] == "train"]) == 2
        assert recovered_s < RECOVERY_TARGET_S
        print(f"\nchunk 2 trained again {recovered_s:.1f}s after PostgreSQL came back")
    finally:
        w.stop()
        api.stop()
        redis.stop()
        engine.dispose()
        pg.close()


def test_broker_down_at_the_end_of_a_phase(store, tmp_path: Path):
    """Redis dies while a chunk trains, so its follow-up cannot be sent: it is retried, noted, and sent by
    the sweep once Redis is back (not after ITERS_REQUEUE_AFTER_S)."""
    db_url, factory = store
    art, calls = tmp_path / "artifacts", tmp_path / "calls.log"
    redis = RedisServer(tmp_path)
    env = worker_env(db_url, redis.url, art, ITERS_STEPS="fakes:FakeSteps", FAKE_CALL_LOG=calls,
                     FAKE_TRAIN_S=4, ITERS_REQUEUE_AFTER_S=600, ITERS_ENQUEUE_RETRY_S=1)
    api = ApiServer(db_url, redis.url, art)
    w = Worker(env, "survivor", tmp_path)
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", k=300, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0, auto=True)["id"]
        wait_until(lambda: (it := _iteration(factory, rid, 1)) is not None and it.steps_done > 0, 30,
                   "chunk 1 to start", poll=0.05, workers=[w])
        redis.stop()
        wait_until(lambda: _iteration(factory, rid, 1).enqueue_failed_at is not None, 30,
                   "the unsent follow-up to be noted", workers=[w])
        time.sleep(3)  # the sweep tries (and fails) meanwhile
        assert _iteration(factory, rid, 1).status == "shaping"
        redis.start()
        t_up = time.monotonic()
        wait_until(lambda: (it := _iteration(factory, rid, 2)) is not None and it.steps_done > 0,
                   RECOVERY_TARGET_S, "chunk 2 to make progress after Redis came back", poll=0.1, workers=[w])
        recovered_s = time.monotonic() - t_up
        wait_until(lambda: _iteration(factory, rid, 2).status == "done", 30, "the run to finish", workers=[w])
        with factory() as s:
            assert s.get(Run, rid).status == "done"
        assert sorted(fake_calls(calls)) == [("feedback", 1), ("feedback", 2), ("train", 1), ("train", 2)]
        assert recovered_s < RECOVERY_TARGET_S
        print(f"\nchunk 2 progressed {recovered_s:.1f}s after Redis came back")
    finally:
        w.stop()
        api.stop()
        redis.stop()


def test_a_mark_the_core_rejects_never_fails_the_run(store, tmp_path: Path):
    """A mark the worker cannot use (here stored past the API's checks) is rejected with its reason; the
    iteration awaits feedback again and the run goes on once the person resubmits."""
    db_url, factory = store
    art = tmp_path / "artifacts"
    redis = RedisServer(tmp_path)
    api = ApiServer(db_url, redis.url, art)
    w = Worker(worker_env(db_url, redis.url, art, ITERS_STEPS="fakes:FakeSteps", ITERS_RETRY_COUNTDOWN_S=0.2),
               "w", tmp_path)
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", k=300, n=1, m=3, l=5, p=50, lmbda=0.1, seed=0)["id"]
            c.wait_for(rid, ["awaiting_feedback"], timeout_s=30, poll_s=0.1)
            trajs = c.trajectories(rid, 1)
            good = c.add_mark(rid, 1, trajs[0]["id"], 0, 3, {"kind": "action"})["id"]
            with factory() as s:
                it = its.get_iteration(s, rid, 1)
                bad = add_mark(s, it.id, trajs[1]["id"], 0, 4, {"kind": "rule", "rule": "COUNT(action == 0) > 3"},
                               None).id
                s.commit()
            c.submit(rid, 1)
            wait_until(lambda: {m["id"]: m["status"] for m in c.marks(rid, 1)}.get(bad) == "rejected", 30,
                       "the mark to be rejected", workers=[w])
            marks = {m["id"]: m for m in c.marks(rid, 1)}
            assert "do not satisfy their rule" in marks[bad]["reason"] and marks[good]["status"] == "pending"
            assert c.run(rid)["status"] == "awaiting_feedback" and c.run(rid)["error"] is None
            assert c.iteration(rid, 1)["status"] == "awaiting_feedback"
            c.delete_mark(rid, 1, bad)
            c.submit(rid, 1)
            wait_until(lambda: c.run(rid)["status"] in ("done", "failed"), 30, "the run to finish", workers=[w])
            assert c.run(rid)["status"] == "done"
            assert c.iteration(rid, 1)["metrics"]["feedback"]["marks"] == 1
            assert [m["status"] for m in c.marks(rid, 1)] == ["applied"]
    finally:
        w.stop()
        api.stop()
        redis.stop()


def test_a_worker_killed_mid_chunk_redoes_at_most_2000_steps(store, tmp_path: Path):
    """The real core: a worker SIGKILLed well inside a chunk; the next one resumes the chunk from its last
    mid-chunk checkpoint (saved every 2,000 transitions), so the steps it redoes — the progress stored at
    the kill minus the step it resumed at — are at most 2,000."""
    import json

    from iters.core.chunk_checkpoint import DEFAULT_EVERY, partial_path

    db_url, factory = store
    art = tmp_path / "artifacts"
    redis = RedisServer(tmp_path)
    api = ApiServer(db_url, redis.url, art)
    a = Worker(worker_env(db_url, redis.url, art), "a-killed", tmp_path)
    b = None
    k = 3 * DEFAULT_EVERY
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", k=k, n=1, m=3, l=5, p=50, lmbda=0.1, seed=0, b0_episodes=3,
                               eval_episodes=3, summary_episodes=3,
                               dqn={"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50,
                                    "buffer_size": 5000})["id"]
            partial = partial_path(art / f"run_{rid}", 1)
            wait_until(lambda: (partial / "meta.json").exists() and _iteration(factory, rid, 1).steps_done
                       >= DEFAULT_EVERY + 500, 240, "chunk 1 past its first mid-chunk checkpoint", poll=0.05,
                       workers=[a])
            a.kill()
            at_kill = _iteration(factory, rid, 1).steps_done  # the progress the person saw last
            saved = json.loads((partial / "meta.json").read_text())["done"]
            b = Worker(worker_env(db_url, redis.url, art), "b-resumes", tmp_path)
            t_kill = time.monotonic()
            first = wait_until(lambda: (it := _iteration(factory, rid, 1)).claimed_by
                               and it.claimed_by.endswith(f":{b.proc.pid}") and it.steps_done > 0
                               and it.steps_done, RECOVERY_TARGET_S, "b to train on", poll=0.05, workers=[b])
            resumed_s = time.monotonic() - t_kill
            c.wait_for(rid, ["awaiting_feedback"], timeout_s=240, poll_s=0.2)
        meta = json.loads((art / f"run_{rid}" / "ckpt" / "iter_1" / "meta.json").read_text())
        assert meta["resumed_at"] == saved and saved >= DEFAULT_EVERY and meta["num_timesteps"] == k
        assert first > saved  # b's first progress is after the checkpoint, not from step 0
        redone = at_kill - meta["resumed_at"]
        assert 0 < redone <= DEFAULT_EVERY, (at_kill, meta["resumed_at"])
        assert not partial.exists()
        with factory() as s:
            it1 = its.get_iteration(s, rid, 1)
            assert it1.steps_done == k and it1.status == "awaiting_feedback"
            assert len([x for x in it1.claims if x["phase"] == "train"]) == 2
        assert resumed_s < RECOVERY_TARGET_S
        print(f"\nkilled at step {at_kill}, resumed at {meta['resumed_at']}: {redone} steps redone; "
              f"training again {resumed_s:.1f}s after the kill")
    finally:
        a.kill()
        if b is not None:
            b.stop()
        api.stop()
        redis.stop()
