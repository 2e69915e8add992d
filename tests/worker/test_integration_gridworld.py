"""GridWorld end to end with the real core: API (uvicorn thread) + real Redis + real worker processes.

Tiny budgets (k of a few hundred steps, small DQN, B⁽⁰⁾ of 5 episodes) so the whole file takes about
a minute or two on a loaded 2-core machine.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from iters.client.rest import ItersClient
from iters.client.simulate import simulate_run
from iters.store import iterations as its
from iters.store.models import Run

from .harness import ApiServer, Worker, flush_redis_db, wait_until, worker_env

REDIS = "redis://127.0.0.1:6379/5"
pytestmark = [pytest.mark.redis, pytest.mark.slow]
SMALL_DQN = {"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50, "buffer_size": 5000}
# tiny budgets: the run's own parameters (the worker's environment has none)
FAST = {"b0_episodes": 5, "eval_episodes": 5, "summary_episodes": 5}


class StatusWatcher:
    """Polls the store and records every (iteration, status) change it sees, in order."""

    def __init__(self, factory, run_id: int) -> None:
        self.factory, self.run_id = factory, run_id
        self.seen: list[tuple[int, str]] = []
        self._last: dict[int, str] = {}
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)
        self._t.start()

    def _loop(self) -> None:
        while not self._stop.wait(0.05):
            self._poll()

    def _poll(self) -> None:
        with self.factory() as s:
            for it in its.list_iterations(s, self.run_id):
                if self._last.get(it.index) != it.status:
                    self._last[it.index] = it.status
                    self.seen.append((it.index, it.status))

    def stop(self) -> list[tuple[int, str]]:
        """Stop polling; one last read after the loop ends, so the final states are never missed (under load the
        last timed poll can come before the last iteration's status is written)."""
        self._stop.set()
        self._t.join()
        self._poll()
        return self.seen


def _checkpoint_meta(artifacts: Path, run_id: int) -> dict[int, dict]:
    out = {}
    for meta in (artifacts / f"run_{run_id}" / "ckpt").glob("iter_*/meta.json"):
        out[int(meta.parent.name.split("_")[1])] = json.loads(meta.read_text())
    return out


def test_two_iterations_scripted_over_rest(store, tmp_path: Path):
    db_url, factory = store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, art)
    w = Worker(worker_env(db_url, REDIS, art), "w1", tmp_path)
    try:
        with ItersClient(api.url) as c:
            # scaled R_s inputs: on this tiny B⁽⁰⁾ raw ones (GridWorld's default) leave marked and unmarked
            # windows within 0.1 of each other
            run = c.create_run("gridworld", k=200, n=2, m=3, l=5, p=200, lmbda=0.1, seed=1, dqn=SMALL_DQN, **FAST,
                               rs_scale_inputs=True)
            watcher = StatusWatcher(factory, run["id"])
            t0 = time.monotonic()
            res = simulate_run(c, run["id"], timeout_s=240, poll_s=0.2)
            wall = time.monotonic() - t0
            seen = watcher.stop()
            assert res.final_status == "done", w.log()[-3000:]
            assert res.iterations == [1, 2]
            assert res.marks_posted[1] >= 1  # an untrained GridWorld policy never reaches the goal
            for i in (1, 2):
                stored = c.marks(run["id"], i)
                assert len(stored) == res.marks_posted[i]
                assert all(m["explanation"] == {"kind": "action"} and m["end_step"] - m["start_step"] == 3
                           for m in stored)
            its_api = c.iterations(run["id"])
            assert [it["status"] for it in its_api] == ["done", "done"]
            fb1 = its_api[0]["metrics"]["feedback"]
            # R_s was fitted on the augmented marks: marked windows predicted clearly below unmarked ones
            assert fb1["marks"] == res.marks_posted[1] and fb1["buffer_size"] > 0
            assert fb1["rs_marked_mean"] < fb1["rs_unmarked_mean"] - 0.1
            assert its_api[1]["metrics"]["feedback"]["buffer_size"] >= fb1["buffer_size"]
            assert (art / f"run_{run['id']}" / "feedback" / "iter_1" / "rs.pt").exists()
            # what R_s learned, per step of the reviewed trajectories: marked steps penalised most
            trajs1 = {t["id"]: t for t in c.trajectories(run["id"], 1)}
            m0 = c.marks(run["id"], 1)[0]
            pen = [st["shaping"] for st in trajs1[m0["trajectory_id"]]["steps"]]
            assert all(p is not None for p in pen) and min(pen) < 0
            assert min(pen[m0["start_step"]:m0["end_step"] + 1]) <= min(pen[:m0["start_step"]] or [0.0])
            # iteration 1 trained with no R_s; iteration 2 shows the R_s it trained with (iteration 1's) per step
            assert all(st["shaping_before"] is None for t in trajs1.values() for st in t["steps"])
            before2 = [st["shaping_before"] for t in c.trajectories(run["id"], 2) for st in t["steps"]]
            assert all(isinstance(v, float) for v in before2) and min(before2) < 0
            # the change on each marked range, stored per mark: from no R_s (0) to the refit's penalty
            effects = {e["mark_id"]: e for e in fb1["mark_effects"]}
            assert set(effects) == {m["id"] for m in c.marks(run["id"], 1)}
            e0 = effects[m0["id"]]
            assert e0["before"] == 0.0 and e0["after"] == pytest.approx(sum(pen[m0["start_step"]:m0["end_step"] + 1]))
            assert e0["change"] < 0
            # per marked / unmarked step of the summary: the means of the stored per-step λ·R_s
            ranks = {t["id"]: t["rank"] for t in trajs1.values()}
            marked = {(ranks[m["trajectory_id"]], s) for m in c.marks(run["id"], 1)
                      for s in range(m["start_step"], m["end_step"] + 1)}
            split: dict[bool, list[float]] = {True: [], False: []}
            for t in trajs1.values():
                for j, st in enumerate(t["steps"]):
                    split[(t["rank"], j) in marked].append(st["shaping"])
            eff = fb1["effect"]
            assert eff["marked_before"] == 0.0 and eff["marked_steps"] == len(split[True])
            assert eff["marked_after"] == pytest.approx(sum(split[True]) / len(split[True]))
            assert eff["unmarked_after"] == pytest.approx(sum(split[False]) / len(split[False]))
            # status changes, in order, for each iteration. A 50 ms poll can miss a short state (shaping, and
            # awaiting_feedback when the scripted client answers at once), so that the feedback was submitted
            # while awaiting it is checked on the stored submitted_at instead of on the sample.
            with factory() as s:
                submitted = {it.index: it.submitted_at for it in its.list_iterations(s, run["id"])}
            for i in (1, 2):
                statuses = [st for j, st in seen if j == i]
                assert statuses[0] == "training" and statuses[-1] == "done"
                assert submitted[i] is not None
                if "awaiting_feedback" in statuses:
                    assert statuses.index("awaiting_feedback") < statuses.index("done")
            meta = _checkpoint_meta(art, run["id"])
            assert {i: m["num_timesteps"] for i, m in meta.items()} == {1: 200, 2: 400}
            timings = {i: it["timings"] for i, it in enumerate(its_api, 1)}
            print(f"\nwall {wall:.1f}s; timings: {json.dumps(timings[1], default=str)[:1500]}")
    finally:
        w.stop()
        api.stop()


def test_sigkill_mid_chunk_resumes_from_checkpoint(store, tmp_path: Path):
    db_url, factory = store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    env = worker_env(db_url, REDIS, art)
    api = ApiServer(db_url, REDIS, art)
    k = 1500
    w1 = Worker(env, "victim", tmp_path)
    w2 = None
    try:
        with ItersClient(api.url) as c:
            run = c.create_run("gridworld", k=k, n=2, m=3, l=5, p=200, lmbda=0.1, seed=2, dqn=SMALL_DQN, **FAST,
                               auto=True)
            rid = run["id"]

            def chunk2_midway() -> bool:
                with factory() as s:
                    it = its.get_iteration(s, rid, 2)
                    return it is not None and it.status == "training" and 300 <= it.steps_done < k - 300
            wait_until(chunk2_midway, 240, "chunk 2 to be half-trained", poll=0.05, workers=[w1])
            with factory() as s:
                marks1 = [(m.id, m.start_step, m.end_step) for m in its.marks_for_iteration(s, rid, 1)]
                steps_at_kill = its.get_iteration(s, rid, 2).steps_done
            w1.kill()
            assert marks1, "the simulated user marked iteration 1"
            assert 2 not in _checkpoint_meta(art, rid)  # chunk 2 had not been checkpointed
            w2 = Worker(env, "rescuer", tmp_path)

            def finished() -> bool:
                with factory() as s:
                    return s.get(Run, rid).status in ("done", "failed")
            wait_until(finished, 240, "the run to finish after the restart", workers=[w2])
            with factory() as s:
                assert s.get(Run, rid).status == "done"
                rows = its.list_iterations(s, rid)
                assert [r.status for r in rows] == ["done", "done"]
                # no mark lost
                assert [(m.id, m.start_step, m.end_step) for m in its.marks_for_iteration(s, rid, 1)] == marks1
                train_claims = {r.index: [c for c in r.claims if c["phase"] == "train"] for r in rows}
                # chunk 1 trained once; chunk 2 claimed twice (killed, then resumed by the rescuer)
                assert len(train_claims[1]) == 1
                assert [c["worker"].split(":")[0] != "" for c in train_claims[2]] == [True, True]
                assert len(train_claims[2]) == 2 and train_claims[2][0]["worker"] != train_claims[2][1]["worker"]
                assert rows[1].steps_done == k
            meta = _checkpoint_meta(art, rid)
            # resumed from checkpoint 1: chunk 2 started at k steps, ended at 2k (no step trained twice)
            assert meta[1]["num_timesteps"] == k and meta[2]["start_steps"] == k
            assert meta[2]["num_timesteps"] == 2 * k
            print(f"\nkilled at step {steps_at_kill} of chunk 2; claims: {train_claims[2]}")
    finally:
        w1.kill()
        if w2 is not None:
            w2.stop()
        api.stop()


def test_two_runs_on_two_workers(any_store, tmp_path: Path):
    """On SQLite and on PostgreSQL (the multi-machine deployment: Redis + PostgreSQL)."""
    db_url, factory = any_store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    env = worker_env(db_url, REDIS, art)
    api = ApiServer(db_url, REDIS, art)
    workers = [Worker(env, "wa", tmp_path), Worker(env, "wb", tmp_path)]
    try:
        with ItersClient(api.url) as c:
            ids = [c.create_run("gridworld", k=400, n=2, m=3, l=5, p=200, lmbda=0.1, seed=s, dqn=SMALL_DQN, **FAST,
                                auto=True)["id"] for s in (3, 4)]

            def all_done() -> bool:
                return all(c.run(r)["status"] in ("done", "failed") for r in ids)
            wait_until(all_done, 300, "both runs to finish", workers=workers)
        spans: dict[int, list[tuple[float, str]]] = {}
        with factory() as s:
            for rid in ids:
                assert s.get(Run, rid).status == "done"
                rows = its.list_iterations(s, rid)
                assert [r.status for r in rows] == ["done", "done"]
                for r in rows:  # each chunk trained exactly once, by one worker
                    assert len([c for c in r.claims if c["phase"] == "train"]) == 1
                    # the feedback learned from the marks its simulated user stored, no more, no fewer
                    assert r.metrics["feedback"]["marks"] == len(its.marks_for_iteration(s, rid, r.index))
                spans[rid] = [(c["at"], c["worker"]) for r in rows for c in r.claims]
        for rid in ids:
            meta = _checkpoint_meta(art, rid)
            assert {i: m["num_timesteps"] for i, m in meta.items()} == {1: 400, 2: 800}
        used = {w for rid in ids for _, w in spans[rid]}
        assert len(used) == 2, f"both workers did work: {spans}"
        (a0, a1), (b0, b1) = [(min(t for t, _ in spans[r]), max(t for t, _ in spans[r])) for r in ids]
        assert a0 < b1 and b0 < a1, f"the two runs progressed at the same time: {spans}"
    finally:
        for w in workers:
            w.stop()
        api.stop()


def test_b0_windows_set_on_the_run_is_what_the_worker_trains_with(store, tmp_path: Path):
    """``b0_windows`` sent with POST /runs (as the new-run form's Advanced section sends it) reaches the
    worker through the run alone: "full" builds B⁽⁰⁾ of length-l windows only, "all" of every length."""
    import numpy as np

    db_url, factory = store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, art)
    w = Worker(worker_env(db_url, REDIS, art), "w1", tmp_path)
    try:
        with ItersClient(api.url) as c:
            ids = {mode: c.create_run("gridworld", k=100, n=1, m=2, l=5, p=50, lmbda=0.1, seed=5, dqn=SMALL_DQN,
                                      auto=True, b0_windows=mode, **FAST)["id"] for mode in ("full", "all")}
            assert {mode: c.run(rid)["params"]["b0_windows"] for mode, rid in ids.items()} == \
                {"full": "full", "all": "all"}
            wait_until(lambda: all(c.run(r)["status"] in ("done", "failed") for r in ids.values()), 240,
                       "both runs to finish", workers=[w])
            assert [c.run(r)["status"] for r in ids.values()] == ["done", "done"], w.log()[-3000:]
        lengths = {}
        for mode, rid in ids.items():
            b0 = art / f"run_{rid}" / "feedback" / "iter_0"
            assert json.loads((b0 / "result.json").read_text())["b0_windows"] == mode
            assert json.loads((art / f"run_{rid}" / "config.json").read_text())["b0_windows"] == mode
            with np.load(b0 / "buffer.npz") as data:
                lengths[mode] = sorted(set(np.asarray(data["windows"])[:, -1].astype(int).tolist()))
        assert lengths == {"full": [5], "all": [1, 2, 3, 4, 5]}
    finally:
        w.stop()
        api.stop()


def test_a_prefork_worker_steps_a_runs_envs_in_processes_of_their_own(store, tmp_path: Path):
    """The product's worker (Celery's prefork pool, whose children are daemonic) trains a run with
    n_envs = 2 in two env processes, not in-process."""
    db_url, _factory = store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, art)
    w = Worker(worker_env(db_url, REDIS, art), "w1", tmp_path, pool="prefork")
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", k=200, n=2, m=2, l=5, p=50, lmbda=0.1, seed=3, dqn=SMALL_DQN,
                               auto=True, n_envs=2, **FAST)["id"]
            wait_until(lambda: c.run(rid)["status"] in ("done", "failed"), 240, "the run to finish", workers=[w])
            assert c.run(rid)["status"] == "done", w.log()[-3000:]
        meta = _checkpoint_meta(art, rid)
        assert sorted(meta) == [1, 2]
        assert [meta[i]["n_envs"] for i in (1, 2)] == [2, 2]
        assert [meta[i]["env_processes"] for i in (1, 2)] == [2, 2], w.log()[-3000:]
    finally:
        w.stop()
        api.stop()
