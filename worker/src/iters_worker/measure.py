"""Measure one ITERS iteration as the worker runs it, split into its parts.

``python -m iters_worker.measure --env gridworld --k 20000 --m 10 --p 10000`` runs start_run,
train_iteration(1) and apply_feedback(1) through :mod:`iters_worker.pipeline` on a throw-away SQLite
store (the built-in simulated user marks, as with ``auto``), then prints ``iteration.timings``:
train, unroll (summary), evaluate, feedback processing (augment + B/M + R_s fit) and store writes.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m iters_worker.measure")
    ap.add_argument("--env", default="gridworld")
    ap.add_argument("--k", type=int, default=20000)
    ap.add_argument("--m", type=int, default=10)
    ap.add_argument("--p", type=int, default=10000)
    ap.add_argument("--l", type=int, default=None)
    ap.add_argument("--lmbda", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--db", default=None, help="database URL (default: a temporary SQLite file)")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="iters-measure-"))
    os.environ.setdefault("ITERS_ARTIFACTS_DIR", str(tmp / "artifacts"))
    db = args.db or f"sqlite:///{tmp / 'iters.db'}"
    os.environ["ITERS_DATABASE_URL"] = db

    from iters.core.envs.registry import get_task
    from iters.store import iterations as its
    from iters.store.db import make_engine, make_session_factory
    from iters.store.migrate import upgrade_db
    from iters.store.runs import create_run
    from iters.store.users import ensure_local_user
    from iters_worker import pipeline
    from iters_worker.config import get_worker_settings, worker_id
    from iters_worker.steps import LoopSteps

    upgrade_db(db)
    factory = make_session_factory(make_engine(db))
    task = get_task(args.env)
    with factory() as s:
        user = ensure_local_user(s)
        run = create_run(s, user.id, env=args.env, k=args.k, n=2, m=args.m, l=args.l or task.defaults["l"],
                         p=args.p, lmbda=args.lmbda, seed=args.seed, auto=True)
        s.commit()
        run_id = run.id
    ctx = pipeline.Context(factory, get_worker_settings(), worker_id(), LoopSteps())
    wall = {}
    for name, fn in (("start_run", lambda: pipeline.start_run(ctx, run_id)),
                     ("train_iteration", lambda: pipeline.train_iteration(ctx, run_id, 1)),
                     ("apply_feedback", lambda: pipeline.apply_feedback(ctx, run_id, 1))):
        t0 = time.perf_counter()
        fn()
        wall[name] = time.perf_counter() - t0
    with factory() as s:
        it = its.get_iteration(s, run_id, 1)
        t = dict(it.timings)
        fb = it.metrics.get("feedback", {})
    tr, fe = t.get("train", {}), t.get("feedback", {})
    store = (tr.get("progress_writes_s", 0) + tr.get("store_summary_s", 0) + tr.get("store_status_s", 0)
             + fe.get("store_read_s", 0) + fe.get("store_write_s", 0))
    parts = {"train": tr.get("train_s"), "unroll": tr.get("unroll_s"), "evaluate": tr.get("evaluate_s"),
             "feedback": fe.get("feedback_s"), "store": store,
             "feedback.augment": fb.get("augment_seconds"), "feedback.buffer": fb.get("buffer_seconds"),
             "feedback.fit": fb.get("fit_seconds"),
             "train_cpu": tr.get("train_cpu_s"), "feedback_cpu": fe.get("feedback_cpu_s")}
    iteration = wall["train_iteration"] + wall["apply_feedback"]
    print(json.dumps({"env": args.env, "k": args.k, "m": args.m, "p": args.p, "marks": fb.get("marks"),
                      "buffer_size": fb.get("buffer_size"), "iteration_wall_s": iteration,
                      "task_wall_s": wall, "parts_s": parts, "timings": t}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
