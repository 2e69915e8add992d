"""One iteration's feedback processing at a buffer of 100,000 windows: augment p=10,000 + buffer update
(Algorithm 1, vectorised) + R_s retraining (20 epochs, batch 512) — the work of ``loop.apply_feedback``.

B is filled with windows of random-policy episodes (as B⁽⁰⁾ is for GridWorld/Inventory), topped up to
exactly --buffer windows; the mark is the simulated user's (GridWorld: 4 turns, action explanation;
Inventory: 7 days, rule ``COUNT(action > 0) > 5``). Writes bench/results/feedback_processing.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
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

OUT = Path(__file__).parent / "results" / "feedback_processing.json"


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
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--buffer", type=int, default=100_000)
    ap.add_argument("--p", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--envs", nargs="+", default=None)
    a = ap.parse_args()
    repeats = a.repeats or (1 if a.quick else 2)
    envs = a.envs or (["gridworld"] if a.quick else ["gridworld", "inventory"])
    configure_torch_threads(1)
    res = {"date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "buffer": a.buffer, "p": a.p,
           "repeats": repeats, "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                                           "loadavg_start": os.getloadavg(), "torch_threads": 1}, "envs": {}}
    for name in envs:
        task = get_task(name)
        codec = WindowCodec(task, task.defaults["l"])
        windows, trajs = base_windows(task, codec, a.buffer, 0)
        mark = the_mark(task, trajs)
        runs = []
        for r in range(repeats):
            runs.append(one(task, windows, mark, a.p, r))
            print(name, json.dumps(runs[-1]), flush=True)
        res["envs"][name] = {"runs": runs, **{f"{k}_median": float(np.median([x[k] for x in runs]))
                                              for k in ("augment_s", "buffer_update_s", "fit_s", "total_s")}}
    res["machine"]["loadavg_end"] = os.getloadavg()
    res["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=1))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
