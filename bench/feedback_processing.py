"""One iteration's feedback processing at a buffer of 100,000 windows: augment p=10,000 + buffer update
(Algorithm 1, vectorised) + R_s retraining (20 epochs, batch 512) — the work of ``loop.apply_feedback``.

B is filled with windows of random-policy episodes (as B⁽⁰⁾ is for GridWorld/Inventory), topped up to
exactly --buffer windows; the mark is the simulated user's (GridWorld: 4 turns, action explanation;
Inventory: 7 days, rule ``COUNT(action > 0) > 5``). Writes bench/results/feedback_processing.json.
``--quick`` (reduced): GridWorld, 1 repeat at the full sizes; ``--budget full``: both envs, 3 repeats.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

from iters.core.augment import augment_mark
from iters.core.buffer import FeedbackBuffer
from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.explanations import ActionExplanation, RuleExplanation
from iters.core.reward_model import RewardModel, configure_torch_threads
from iters.core.spec import Trajectory
from iters.core.summary import random_act, unroll

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import bench_args, spread, write_result  # noqa: E402


def base_windows(task, codec: WindowCodec, n: int, seed: int) -> tuple[np.ndarray, list[Trajectory]]:
    rng = np.random.default_rng(seed)
    parts, total, trajs, ep = [], 0, [], 0
    while total < n:
        batch = unroll(task, task.defaults.get("env_kwargs"), random_act(task.n_actions, seed + ep), 50,
                       seed + ep, codec, record_frames=False)
        ep += 50
        trajs += batch
        for t in batch:
            w = codec.trajectory_windows(t, rng)
            parts.append(w)
            total += len(w)
    return np.concatenate(parts)[:n], trajs


def the_mark(task, trajs: list[Trajectory]) -> tuple[Trajectory, int, int, object]:
    if task.name == "gridworld":
        for t in trajs:
            a = t.actions
            for s in range(len(a) - 3):
                if np.all(a[s:s + 4] == 1):
                    return t, s, s + 3, ActionExplanation()
    if task.name == "inventory":
        for t in trajs:
            a = t.actions
            for s in range(len(a) - 6):
                if np.sum(a[s:s + 7] > 0) > 5:
                    return t, s, s + 6, RuleExplanation("COUNT(action > 0) > 5")
    raise RuntimeError("no markable window found in the random episodes")


def one(task, windows: np.ndarray, mark, p: int, seed: int) -> dict[str, float]:
    codec = WindowCodec(task, task.defaults["l"])
    buf = FeedbackBuffer(codec, capacity=len(windows) + 2 * p)
    buf.add_initial(windows)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    traj, s, e, expl = mark
    aug = augment_mark(traj.states, traj.actions, s, e, expl, codec, p, rng)
    t1 = time.perf_counter()
    stats = buf.add_iteration([aug])
    t2 = time.perf_counter()
    rs = RewardModel(codec.size, seed=seed)
    fit = rs.fit(buf)
    t3 = time.perf_counter()
    return {"augment_s": t1 - t0, "buffer_update_s": t2 - t1, "fit_s": t3 - t2, "total_s": t3 - t0,
            "buffer_after": stats["size"], "matched": stats["matched"], "val_loss": fit["val_loss"],
            "rs_marked": float(rs.predict(aug.key_window[None])[0])}


def main() -> None:
    def extra(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--buffer", type=int, default=100_000)
        ap.add_argument("--p", type=int, default=10_000)
        ap.add_argument("--repeats", type=int, default=None)
        ap.add_argument("--envs", nargs="+", default=None)
    a = bench_args(__doc__.splitlines()[0], extra=extra)
    repeats = a.repeats or {"smoke": 1, "reduced": 1, "full": 3}[a.budget]
    if a.budget == "smoke":
        a.buffer, a.p = min(a.buffer, 10_000), min(a.p, 1000)
    envs = a.envs or (["gridworld"] if a.budget != "full" else ["gridworld", "inventory"])
    configure_torch_threads(1)
    t_start = time.perf_counter()
    out: dict[str, dict] = {}
    for name in envs:
        task = get_task(name)
        codec = WindowCodec(task, task.defaults["l"])
        windows, trajs = base_windows(task, codec, a.buffer, 0)
        mark = the_mark(task, trajs)
        runs = []
        for r in range(repeats):
            runs.append(one(task, windows, mark, a.p, r))
            print(name, json.dumps(runs[-1]), flush=True)
        out[name] = {"runs": runs, **{k: spread([x[k] for x in runs])
                                      for k in ("augment_s", "buffer_update_s", "fit_s", "total_s")}}
    rows = [[n, e["augment_s"], e["buffer_update_s"], e["fit_s"], e["total_s"], e["runs"][0]["buffer_after"],
             e["runs"][0]["rs_marked"]] for n, e in out.items()]
    write_result("feedback_processing", {
        "title": f"Feedback processing of one iteration at B = {a.buffer:,} windows, p = {a.p:,}",
        "budget": a.budget, "seconds": time.perf_counter() - t_start,
        "config": {"buffer": a.buffer, "p": a.p, "repeats": repeats, "torch_threads": 1, "epochs": 20,
                   "batch": 512},
        "envs": out, "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "tables": [{"title": "seconds per part", "columns": ["env", "augment", "buffer update (Alg. 1)",
                                                           "R_s refit (20 epochs)", "total", "B after",
                                                           "R_s(marked window)"], "rows": rows}],
        "notes": ["R_s refit dominates: 20 epochs over B ∪ A(T) at batch 512 is ≈ 4,300 RMSprop steps of the "
                  "size→128→512→128→1 MLP on one torch thread (2 threads were ~10× slower on the loaded machine).",
                  "R_s(marked window) should approach −1 (the mark's target −M)."],
    }, a.out)
    print(f"wrote {Path(a.out) / 'feedback_processing.json'}")


if __name__ == "__main__":
    main()
