"""Recovery after each single fault, against the real API and real Celery workers.

Every fault runs once on a system of its own: a fresh database on a private PostgreSQL cluster
(``initdb`` in a temporary directory), a private Redis, the API (uvicorn in this process) and
``celery -A iters_worker.app worker`` processes, with the product's recovery timings (heartbeat 5 s, a
claim stale after 30 s, the sweep every 10 s, …; ``--budget smoke`` uses the tests' shortened ones and
judges nothing). The faults:

* **worker SIGKILL mid-chunk**: the worker training chunk 2 is killed; a replacement starts at once (as
  a supervisor restarts it): cleared when it starts;
* **pool child SIGKILL mid-chunk**: a prefork worker's pool child training chunk 2 is killed; the worker
  forks a new child by itself: cleared at the kill;
* **Redis killed and restarted**: Redis dies while iteration 1's marks are applied, so the phase's
  follow-up (chunk 2) cannot be sent; restarted once the worker noted it unsent: cleared at the restart;
* **PostgreSQL stopped and restarted**: ``pg_ctl stop -m immediate`` while chunk 2 trains, down for
  several heartbeats, then started: cleared at the restart;
* **worker SIGKILL mid-chunk, real core** (not with ``smoke``): GridWorld DQN, killed past the chunk's
  first mid-chunk checkpoint; the replacement resumes from it: the steps redone are the progress stored
  at the kill minus the step it resumed at.

The fake-core faults (``tests/worker/fakes.py``, tiny k) post three marks on iteration 1 before the
fault and finish the run after it, so each row also counts the marks lost (not applied exactly once) and
the phases finished twice (the fake core's call log). Recovery is measured from the fault being cleared
to the interrupted work's next progress written to the store (polled every 0.1 s).

    python bench/fault_recovery.py                       # every fault, the product's timings
    python bench/fault_recovery.py --faults postgres     # one fault
    python bench/fault_recovery.py --budget smoke        # the tests' timings, no real core (a smoke)
"""
from __future__ import annotations

import json
import shutil
import signal
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any, Callable

BENCH_DIR = Path(__file__).resolve().parent
ROOT = BENCH_DIR.parent
sys.path.insert(0, str(BENCH_DIR))
sys.path.insert(0, str(ROOT / "tests" / "worker"))
from report import bench_args, bench_command, machine_info, write_result  # noqa: E402
from harness import (TEST_TIMINGS, ApiServer, PostgresServer, RedisServer, Worker, fake_calls,  # noqa: E402
                     progressed_since, wait_until, worker_env)

NAME = "fault_recovery"
TARGET_S = 60.0
REDO_TARGET = 2000
SMOKE_ENQUEUE_RETRY_S = 1.0  # with the tests' timings (smoke), as the tests' broker fault sets it
FAKE_K = 3000  # steps per chunk of the fake core
WAIT_S = 240.0  # longest wait for a recovery (so that a slow one is measured, not cut off)
FAULTS = ("worker_kill", "pool_child_kill", "redis", "postgres", "worker_kill_real_core")
LABELS = {"worker_kill": "worker SIGKILL mid-chunk", "pool_child_kill": "pool child SIGKILL mid-chunk",
          "redis": "Redis killed and restarted", "postgres": "PostgreSQL stopped and restarted",
          "worker_kill_real_core": "worker SIGKILL mid-chunk (real core)"}
CLEARED = {"worker_kill": "replacement worker started", "pool_child_kill": "the kill (a new child forks)",
           "redis": "Redis restarted", "postgres": "PostgreSQL restarted",
           "worker_kill_real_core": "replacement worker started"}


class Stack:
    """One fault's system: a fresh database on the shared PostgreSQL cluster, its own Redis, the API and
    the workers it starts."""

    def __init__(self, pg: PostgresServer, base: Path, name: str, test_timings: bool, fake: dict[str, Any]) -> None:
        """``fake``: the fake core's settings (FAKE_TRAIN_S ...) for the workers that use it; empty for the
        real core."""
        from iters.store.db import make_engine, make_session_factory

        self.dir = base / name
        self.dir.mkdir()
        self.test_timings, self.fake = test_timings, fake
        self.db_url = pg.create_database(f"fault_{name}")
        self.engine = make_engine(self.db_url)
        self.factory = make_session_factory(self.engine)
        self.art, self.calls = self.dir / "artifacts", self.dir / "calls.log"
        self.redis = RedisServer(self.dir)
        self.api = ApiServer(self.db_url, self.redis.url, self.art)
        self.workers: list[Worker] = []

    def worker(self, name: str, fake_core: bool = True, pool: str = "solo", **extra: Any) -> Worker:
        core = {"ITERS_STEPS": "fakes:FakeSteps", "FAKE_CALL_LOG": self.calls, **self.fake} if fake_core else {}
        if self.test_timings:
            extra = {"ITERS_ENQUEUE_RETRY_S": SMOKE_ENQUEUE_RETRY_S, **extra}
        env = worker_env(self.db_url, self.redis.url, self.art, test_timings=self.test_timings, **core, **extra)
        w = Worker(env, name, self.dir, pool=pool)
        self.workers.append(w)
        return w

    def iteration(self, run_id: int, index: int) -> Any:
        from iters.store import iterations as its

        with self.factory() as s:
            return its.get_iteration(s, run_id, index)

    def logs(self) -> str:
        return "\n".join(f"--- {w.name}\n{w.log()[-3000:]}" for w in self.workers)

    def close(self) -> None:
        for w in self.workers:
            w.stop()
        self.api.stop()
        self.redis.stop()
        self.engine.dispose()


def _create_run(c: Any, k: int, n: int) -> int:
    return int(c.create_run("gridworld", k=k, n=n, m=3, l=5, p=50, lmbda=0.1, seed=0)["id"])


def _mark_and_submit(c: Any, rid: int) -> list[int]:
    c.wait_for(rid, ["awaiting_feedback"], timeout_s=WAIT_S, poll_s=0.1)
    trajs = c.trajectories(rid, 1)
    posted = [int(c.add_mark(rid, 1, trajs[r]["id"], 0, 3, {"kind": "action"})["id"]) for r in range(3)]
    c.submit(rid, 1)
    return posted


def _chunk_2_trains(st: Stack, rid: int, workers: list[Worker]) -> str:
    """Wait until chunk 2 reports progress; its claim holder."""
    it = wait_until(lambda: (it := st.iteration(rid, 2)) is not None and it.steps_done > 0 and it, WAIT_S,
                    "chunk 2 to train", poll=0.05, workers=workers)
    return str(it.claimed_by)


def _finish(st: Stack, c: Any, rid: int, posted: list[int], n: int, first: int = 2) -> dict[str, Any]:
    """Submit iterations ``first`` to n without marks until the run ends; marks lost, phases done twice and
    how the run ended."""
    from iters.store import iterations as its
    from iters.store.models import Mark, Run

    for i in range(first, n + 1):
        _, it = c.wait_for(rid, ["awaiting_feedback"], after=i - 1, timeout_s=WAIT_S, poll_s=0.1)
        if it is None:
            break
        c.submit(rid, i)
    wait_until(lambda: c.run(rid)["status"] in ("done", "failed", "stopped"), WAIT_S, "the run to end")
    with st.factory() as s:
        status = s.get(Run, rid).status
        it1 = its.get_iteration(s, rid, 1)
        counted = int(((it1.metrics or {}).get("feedback") or {}).get("marks", 0))
        applied = sum(1 for m in posted if (mk := s.get(Mark, m)) is not None and mk.status == "applied")
    out: dict[str, Any] = {"run_status": status}
    if posted:
        out["marks_lost"] = len(posted) - min(applied, counted)
        out["marks_counted"] = counted
    if st.fake:
        out["phases_done_twice"] = sum(v - 1 for v in Counter(fake_calls(st.calls)).values() if v > 1)
    return out


def _recovered(st: Stack, rid: int, index: int, since: Any, t_clear: float, workers: list[Worker],
               old_holder: str | None = None) -> float:
    """Seconds from ``t_clear`` until iteration ``index`` progressed after ``since`` (under a claim other
    than ``old_holder`` when given)."""
    def moved() -> bool:
        if not progressed_since(st.factory, rid, index, since):
            return False
        return old_holder is None or st.iteration(rid, index).claimed_by not in (None, old_holder) \
            or st.iteration(rid, index).status != "training"
    wait_until(moved, WAIT_S, f"iteration {index} to progress after the fault", poll=0.1, workers=workers)
    return time.monotonic() - t_clear


def worker_kill(st: Stack) -> dict[str, Any]:
    from iters.client.rest import ItersClient
    from iters.store.models import utcnow

    a = st.worker("a-killed")
    with ItersClient(st.api.url) as c:
        rid = _create_run(c, FAKE_K, 2)
        posted = _mark_and_submit(c, rid)
        holder = _chunk_2_trains(st, rid, [a])
        t_fault = time.monotonic()
        a.kill()
        b = st.worker("b-replacement")
        t_clear, since = time.monotonic(), utcnow()
        rec = _recovered(st, rid, 2, since, t_clear, [b], holder)
        return {"fault_s": t_clear - t_fault, "recovery_s": rec, **_finish(st, c, rid, posted, 2)}


def pool_child_kill(st: Stack) -> dict[str, Any]:
    import os

    from iters.client.rest import ItersClient
    from iters.store.models import utcnow

    w = st.worker("prefork", pool="prefork")
    with ItersClient(st.api.url) as c:
        rid = _create_run(c, FAKE_K, 2)
        posted = _mark_and_submit(c, rid)
        holder = _chunk_2_trains(st, rid, [w])
        child = int(holder.rsplit(":", 1)[1])
        if child == w.proc.pid or child not in w.pool_children():
            raise RuntimeError(f"chunk 2 is held by {holder}, not by a pool child of {w.proc.pid}")
        os.kill(child, signal.SIGKILL)
        t_clear, since = time.monotonic(), utcnow()
        rec = _recovered(st, rid, 2, since, t_clear, [w], holder)
        return {"fault_s": 0.0, "recovery_s": rec, **_finish(st, c, rid, posted, 2)}


def redis_restart(st: Stack) -> dict[str, Any]:
    from iters.client.rest import ItersClient
    from iters.store.models import utcnow

    w = st.worker("w", FAKE_FEEDBACK_S=5)
    with ItersClient(st.api.url) as c:
        rid = _create_run(c, FAKE_K, 2)
        posted = _mark_and_submit(c, rid)
        wait_until(lambda: (it := st.iteration(rid, 1)).claim_phase == "feedback" and it.claimed_by, WAIT_S,
                   "the feedback to be claimed", poll=0.05, workers=[w])
        t_fault = time.monotonic()
        st.redis.stop()
        wait_until(lambda: (it := st.iteration(rid, 2)) is not None and it.enqueue_failed_at is not None, WAIT_S,
                   "the unsent chunk 2 to be noted", workers=[w])
        time.sleep(1.0)
        st.redis.start()
        t_clear, since = time.monotonic(), utcnow()
        rec = _recovered(st, rid, 2, since, t_clear, [w])
        return {"fault_s": t_clear - t_fault, "recovery_s": rec, **_finish(st, c, rid, posted, 2)}


def postgres_restart(st: Stack, pg: PostgresServer, down_s: float) -> dict[str, Any]:
    import httpx

    from iters.client.rest import ItersClient
    from iters.store.models import utcnow

    w = st.worker("w")
    with ItersClient(st.api.url) as c:
        rid = _create_run(c, FAKE_K, 2)
        posted = _mark_and_submit(c, rid)
        _chunk_2_trains(st, rid, [w])
        t_fault = time.monotonic()
        pg.stop()
        api_status = httpx.get(f"{st.api.url}/api/v1/runs/{rid}", timeout=30).status_code
        time.sleep(max(0.0, down_s - (time.monotonic() - t_fault)))
        pg.start()
        t_clear, since = time.monotonic(), utcnow()
        rec = _recovered(st, rid, 2, since, t_clear, [w])
        return {"fault_s": t_clear - t_fault, "recovery_s": rec, "api_status_while_down": api_status,
                **_finish(st, c, rid, posted, 2)}


def worker_kill_real_core(st: Stack) -> dict[str, Any]:
    from iters.client.rest import ItersClient
    from iters.core.chunk_checkpoint import DEFAULT_EVERY, partial_path
    from iters.store.models import utcnow

    k = 3 * DEFAULT_EVERY
    a = st.worker("a-killed-real", fake_core=False)
    with ItersClient(st.api.url) as c:
        rid = int(c.create_run("gridworld", k=k, n=1, m=3, l=5, p=50, lmbda=0.1, seed=0, b0_episodes=3,
                               eval_episodes=3, summary_episodes=3,
                               dqn={"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50,
                                    "buffer_size": 5000})["id"])
        partial = partial_path(st.art / f"run_{rid}", 1)
        wait_until(lambda: (partial / "meta.json").exists() and st.iteration(rid, 1).steps_done
                   >= DEFAULT_EVERY + 500, 900, "chunk 1 past its first mid-chunk checkpoint", poll=0.05,
                   workers=[a])
        holder = st.iteration(rid, 1).claimed_by
        t_fault = time.monotonic()
        a.kill()
        at_kill = int(st.iteration(rid, 1).steps_done)
        b = st.worker("b-resumes-real", fake_core=False)
        t_clear, since = time.monotonic(), utcnow()
        rec = _recovered(st, rid, 1, since, t_clear, [b], holder)
        c.wait_for(rid, ["awaiting_feedback"], timeout_s=900, poll_s=0.2)
        meta = json.loads((st.art / f"run_{rid}" / "ckpt" / "iter_1" / "meta.json").read_text())
        resumed_at = meta.get("resumed_at")
        out = {"fault_s": t_clear - t_fault, "recovery_s": rec, "k": k, "steps_at_kill": at_kill,
               "resumed_at": resumed_at, "steps_redone": None if resumed_at is None else at_kill - int(resumed_at),
               "num_timesteps": meta.get("num_timesteps")}
        return {**out, **_finish(st, c, rid, [], 1, first=1)}


def stop_on_sigterm() -> None:
    """Let SIGTERM end the bench through its ``finally`` blocks (the servers it started stop with it)."""
    signal.signal(signal.SIGTERM, lambda signum, _frame: sys.exit(128 + signum))


def _cell_s(v: Any) -> Any:
    return round(float(v), 1) if isinstance(v, (int, float)) else v


def recovery_timings(smoke: bool) -> dict[str, float]:
    """The recovery timings the workers run with: the product's defaults, or the tests' (smoke)."""
    from iters.settings import Settings
    from iters_worker import config

    if smoke:
        return {**{k.removeprefix("ITERS_").lower(): float(v) for k, v in TEST_TIMINGS.items()},
                "enqueue_retry_s": SMOKE_ENQUEUE_RETRY_S}
    return {"heartbeat_s": config.HEARTBEAT_S, "stale_after_s": Settings.model_fields["stale_after_s"].default,
            "requeue_after_s": config.REQUEUE_AFTER_S, "recovery_interval_s": config.RECOVERY_INTERVAL_S,
            "progress_interval_s": config.PROGRESS_INTERVAL_S,
            "enqueue_retry_s": config.WorkerSettings.model_fields["enqueue_retry_s"].default}


def run_fault(f: str, pg: PostgresServer, base: Path, smoke: bool, fake: dict[str, Any],
              pg_down_s: float) -> dict[str, Any]:
    """Inject one fault on a system of its own; its figures (or ``error``) and ``seconds``."""
    st = Stack(pg, base, f, smoke, fake if f != "worker_kill_real_core" else {})
    runs: dict[str, Callable[[], dict[str, Any]]] = {
        "worker_kill": lambda: worker_kill(st), "pool_child_kill": lambda: pool_child_kill(st),
        "redis": lambda: redis_restart(st), "postgres": lambda: postgres_restart(st, pg, pg_down_s),
        "worker_kill_real_core": lambda: worker_kill_real_core(st)}
    t0 = time.perf_counter()
    try:
        out = runs[f]()
    except Exception as exc:  # recorded; the other faults still run
        traceback.print_exc()
        print(st.logs(), file=sys.stderr)
        out = {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"}
    finally:
        if not pg.running():
            pg.start()
        st.close()
    out["seconds"] = time.perf_counter() - t0
    return out


def targets_of(results: dict[str, dict[str, Any]], label: str, judge: bool) -> list[dict[str, Any]]:
    """One row per fault (≤ 60 s), the steps redone (≤ 2,000) and the fake-core runs' integrity; ``met`` is
    None unless ``judge``."""
    out = []
    for f, r in results.items():
        rec = r.get("recovery_s")
        note = r.get("error") or f"cleared at: {CLEARED[f]}; the fault lasted {r.get('fault_s', 0):.1f} s"
        out.append({"item": f"{LABELS[f]}: fault cleared → next progress ({label})",
                    "target": f"≤ {TARGET_S:.0f} s", "measured": None if rec is None else round(rec, 1),
                    "met": (rec is not None and rec <= TARGET_S) if judge else None, "note": note})
    if "worker_kill_real_core" in results:
        r = results["worker_kill_real_core"]
        redo = r.get("steps_redone")
        note = r.get("error") or (f"killed at step {r.get('steps_at_kill')} of {r.get('k')}, resumed at "
                                  f"{r.get('resumed_at')}")
        out.append({"item": f"worker SIGKILL mid-chunk (real core): steps redone ({label})",
                    "target": f"≤ {REDO_TARGET:,}", "measured": redo,
                    "met": (redo is not None and 0 <= redo <= REDO_TARGET) if judge else None, "note": note})
    fake = [r for f, r in results.items() if f != "worker_kill_real_core"]
    if fake:
        lost = sum(int(r.get("marks_lost") or 0) for r in fake)
        twice = sum(int(r.get("phases_done_twice") or 0) for r in fake)
        done = sum(1 for r in fake if r.get("run_status") == "done")
        ok = all("error" not in r for r in fake) and lost == 0 and twice == 0 and done == len(fake)
        out.append({"item": "fake-core faults: marks lost, phases done twice, runs ended done",
                    "target": "0, 0, all", "measured": f"{lost}, {twice}, {done} of {len(fake)}",
                    "met": ok if judge else None, "note": "three marks posted on iteration 1 before each fault"})
    return out


def main() -> None:
    stop_on_sigterm()

    def extra(ap: Any) -> None:
        ap.add_argument("--faults", nargs="+", choices=FAULTS, default=None,
                        help="the faults to inject (default: all; with smoke all but the real core)")
    a = bench_args(__doc__.splitlines()[0], extra=extra)
    smoke = a.budget == "smoke"
    faults = a.faults or [f for f in FAULTS if not (smoke and f == "worker_kill_real_core")]
    fake = {"FAKE_TRAIN_S": 4 if smoke else 10}
    pg_down_s = 6.0 if smoke else 15.0
    start_machine = machine_info()
    t_all = time.perf_counter()
    timings = recovery_timings(smoke)
    results: dict[str, dict[str, Any]] = {}
    base = Path(tempfile.mkdtemp(prefix="iters-faults-"))
    try:
        pg = PostgresServer(base)
        try:
            for f in faults:
                results[f] = run_fault(f, pg, base, smoke, fake, pg_down_s)
                print(f, results[f], flush=True)
        finally:
            pg.close()
    finally:
        shutil.rmtree(base, ignore_errors=True)

    label = "the tests' shortened timings (smoke)" if smoke else "the product's default timings"
    rows = [[LABELS[f], "real (GridWorld DQN)" if f == "worker_kill_real_core" else "fake", CLEARED[f],
             _cell_s(r.get("fault_s")), _cell_s(r.get("recovery_s")), r.get("steps_redone"), r.get("marks_lost"),
             r.get("phases_done_twice"), r.get("run_status"), r.get("error")] for f, r in results.items()]
    api_down = results.get("postgres", {}).get("api_status_while_down", "–")
    notes = [f"Timings: {label}: " + ", ".join(f"{k} {v:g}" for k, v in timings.items()) + ".",
             f"Fake core (tests/worker/fakes.py): GridWorld-shaped trajectories, no torch, k = {FAKE_K:,} in "
             f"{fake['FAKE_TRAIN_S']} s per chunk; a run of n = 2 iterations, three marks on iteration 1; the "
             "fault hits chunk 2 (Redis: iteration 1's feedback phase).",
             f"PostgreSQL: stopped with pg_ctl -m immediate (every connection cut, as in a crash), down "
             f"{pg_down_s:g} s; the API answered {api_down} to GET /runs/{{id}} meanwhile.",
             "Redis: SIGKILLed without persistence (queued messages lost) during the feedback phase; restarted "
             "1 s after the worker noted the phase's follow-up as unsent (after enqueue_retry_s of retries).",
             "Real core: GridWorld, k = 6,000, net 32×32; the mid-chunk checkpoint is saved every 2,000 "
             "transitions; steps redone = the progress stored at the kill − the step the replacement resumed "
             "at (the stored progress lags the true step by at most one progress interval).",
             "A killed worker's (or pool child's) claim is taken over once its heartbeat is stale_after_s old "
             "and a recovery sweep has run, so those faults take about stale_after_s (+ up to one sweep "
             "interval) to recover."]
    write_result(NAME, {
        "title": "Recovery after a single fault (worker, pool child, Redis, PostgreSQL)",
        "budget": a.budget, "seconds": time.perf_counter() - t_all, "machine": start_machine,
        "command": bench_command("bench/fault_recovery.py"),
        "config": {"faults": faults, "timings": timings, "fake_core": {"k": FAKE_K, **fake},
                   "postgres_down_s": pg_down_s, "target_s": TARGET_S, "redo_target_steps": REDO_TARGET},
        "faults": results,
        "tables": [{"title": f"per fault ({label})",
                    "columns": ["fault", "core", "cleared at", "fault lasted s", "cleared → next progress s",
                                "steps redone", "marks lost", "phases done twice", "run ended", "error"],
                    "rows": rows}],
        "targets": targets_of(results, label, judge=not smoke), "notes": notes,
    }, a.out)


if __name__ == "__main__":
    main()
