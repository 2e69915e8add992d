"""R_s fit quality with raw window inputs (the reference) vs inputs scaled to [0, 1] by their bounds.

One feedback round per env, as ``loop.apply_feedback`` does it: B⁽⁰⁾ from random-policy episodes, the
simulated user's first mark (GridWorld: 4 turns, action explanation; Inventory: 7 days with > 5 orders,
rule ``COUNT(action > 0) > 5``) augmented p times, Algorithm 1, then one R_s fit (20 epochs, batch 512)
for each variant from the same seed. Reported: train/validation MSE, R_s of the real marked window
(target −1), of its augmented copies, and — the part shaping depends on — of B⁽⁰⁾ windows grouped by
whether Algorithm 1 marked them (Inventory: by number of orders in full 7-day windows; only > 5 is marked).

    python bench/studies/rs_input_scaling.py --budget reduced    # B⁽⁰⁾ 100 / 400 episodes, p = 10,000
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from iters.core.augment import augment_mark
from iters.core.buffer import FeedbackBuffer
from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.reward_model import RewardModel, configure_torch_threads
from iters.core.summary import random_act, unroll

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # bench/, for report
from report import bench_args, machine_info, write_result  # noqa: E402
from rs_refit_modes import marks  # noqa: E402

NAME = "rs_input_scaling"
B0_EPISODES = {"smoke": {"gridworld": 20, "inventory": 40}, "reduced": {"gridworld": 100, "inventory": 400},
               "full": {"gridworld": 100, "inventory": 2000}}


def run_env(name: str, b0_episodes: int, p: int, seed: int = 0) -> list[dict]:
    task = get_task(name)
    codec = WindowCodec(task, task.defaults["l"])
    trajs = unroll(task, task.defaults.get("env_kwargs"), random_act(task.n_actions, seed), b0_episodes, seed, codec,
                   record_frames=False)
    rng = np.random.default_rng(seed)
    b0 = np.concatenate([codec.trajectory_windows(t, rng) for t in trajs])
    buf = FeedbackBuffer(codec, capacity=len(b0) + p)
    buf.add_initial(b0)
    (traj, s, e, expl), = marks(task, trajs, 1)
    aug = augment_mark(traj.states, traj.actions, s, e, expl, codec, p, rng)
    stats = buf.add_iteration([aug])
    L = buf.windows[:, -1]
    acts = buf.windows[:, codec.actions_slice]
    n_act = (acts > 0) & (np.arange(codec.l)[None, :] < L[:, None])
    is_b0 = np.arange(len(buf)) < len(b0)
    out = []
    for variant, bounds in (("raw", None), ("scaled", codec.bounds())):
        rs = RewardModel(codec.size, seed=seed, input_bounds=bounds)
        t0 = time.perf_counter()
        fit = rs.fit(buf)
        row = {"env": name, "variant": variant, "fit_s": time.perf_counter() - t0, "b0_windows": len(b0),
               "matched_b0": stats["matched"], "train_loss": fit["train_loss"], "val_loss": fit["val_loss"]}
        pred = rs.predict(buf.windows)
        row["real_marked"] = float(rs.predict(aug.key_window[None])[0])
        row["augmented"] = float(pred[~is_b0].mean())
        full = is_b0 & (L == codec.l)
        row["b0_marked"] = float(pred[is_b0 & (buf.counts > 0)].mean())
        row["b0_unmarked_same_L"] = float(pred[full & (buf.counts == 0)].mean())
        row["b0_unmarked_other_L"] = float(pred[is_b0 & (L != codec.l) & (buf.counts == 0)].mean())
        if name == "inventory":
            orders = n_act.sum(1)
            row["b0_by_orders"] = {int(o): float(pred[full & (orders == o)].mean())
                                   for o in range(3, codec.l + 1) if np.any(full & (orders == o))}
        print(row, flush=True)
        out.append(row)
    return out


def main() -> None:
    def extra(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--envs", nargs="+", default=["gridworld", "inventory"])
        ap.add_argument("--p", type=int, default=10_000)
    a = bench_args(__doc__.splitlines()[0], extra=extra)
    if a.budget == "smoke":
        a.p = min(a.p, 1000)
    configure_torch_threads(1)
    machine = machine_info()
    t0 = time.perf_counter()
    rows = [r for env in a.envs for r in run_env(env, B0_EPISODES[a.budget][env], a.p)]
    table = {"title": "one feedback round, R_s means (target −1 for marked, 0 for unmarked)",
             "columns": ["env", "inputs", "B⁽⁰⁾", "train MSE", "val MSE", "real marked window", "augmented copies",
                         "B⁽⁰⁾ marked by Alg. 1", "B⁽⁰⁾ unmarked, L = l", "B⁽⁰⁾ unmarked, L < l", "fit s"],
             "rows": [[r["env"], r["variant"], r["b0_windows"], r["train_loss"], r["val_loss"], r["real_marked"],
                       r["augmented"], r["b0_marked"], r["b0_unmarked_same_L"], r["b0_unmarked_other_L"], r["fit_s"]]
                      for r in rows]}
    tables = [table]
    inv = [r for r in rows if "b0_by_orders" in r]
    if inv:
        keys = sorted({k for r in inv for k in r["b0_by_orders"]})
        tables.append({"title": "Inventory: R_s of full 7-day B⁽⁰⁾ windows by number of orders (> 5 is marked, M = 1)",
                       "columns": ["inputs", *[f"{k} orders" for k in keys]],
                       "rows": [[r["variant"], *[r["b0_by_orders"].get(k) for k in keys]] for r in inv]})
    gap = {r["env"] + "/" + r["variant"]: r["b0_marked"] - r["b0_unmarked_same_L"] for r in rows}
    write_result(NAME, {
        "title": "R_s inputs: raw (reference) vs scaled to [0, 1] by the window bounds, same buffer and seed",
        "budget": a.budget, "machine": machine, "seconds": time.perf_counter() - t0,
        "config": {"p": a.p, "b0_episodes": B0_EPISODES[a.budget], "epochs": 20, "batch": 512},
        "rows": rows, "tables": tables,
        "targets": [{"item": f"{k}: R_s(marked B⁽⁰⁾) − R_s(unmarked B⁽⁰⁾, L = l)", "target": "≈ −1 (separated)",
                     "measured": v, "met": None} for k, v in gap.items()],
        "notes": ["The shaping penalty only changes behaviour through the *difference* between what R_s gives the "
                  "marked pattern and what it gives similar unmarked behaviour; a model that scores every L = l "
                  "window alike adds a near-constant per step."],
    }, a.out)


if __name__ == "__main__":
    main()
