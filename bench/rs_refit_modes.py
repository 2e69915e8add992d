"""R_s refit: the reference's full refit (20 epochs over all of B) vs the incremental one (20 epochs over
the changed rows + an equal-size rehearsal sample of the rest), side by side on the same marks.

For each env: B⁽⁰⁾ from the env's reference B⁽⁰⁾ size of random-policy episodes, then ``--iterations``
feedback rounds of one simulated-user-style mark each (GridWorld: 4 turns, action explanation; Inventory:
7 days with > 5 orders, rule ``COUNT(action > 0) > 5``), augmented p times and added by Algorithm 1. Two
R_s models (same seed) follow the same buffer: one refits fully, one incrementally; the two fits of an
iteration run back to back (alternating which goes first) so they see the same machine load.
Quality after each refit, for both: MSE against −M over all of B, R_s of the real marked windows (target:
−M of their augmented copies) and of the unmarked windows (target 0).

    python bench/rs_refit_modes.py --budget reduced     # GridWorld + Inventory, 3 feedback rounds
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import bench_args, machine_info, write_result  # noqa: E402

NAME = "rs_refit_modes"


def marks(task, trajs, count: int) -> list:
    """``count`` distinct marks the simulated user would make, from different random episodes."""
    from iters.core.explanations import ActionExplanation, RuleExplanation

    out = []
    for t in trajs:
        a = t.actions
        if task.name == "gridworld":
            hit = [s for s in range(len(a) - 3) if np.all(a[s:s + 4] == 1)]
            if hit:
                out.append((t, hit[0], hit[0] + 3, ActionExplanation()))
        else:
            hit = [s for s in range(len(a) - 6) if np.sum(a[s:s + 7] > 0) > 5]
            if hit:
                out.append((t, hit[0], hit[0] + 6, RuleExplanation("COUNT(action > 0) > 5")))
        if len(out) == count:
            return out
    raise RuntimeError(f"only {len(out)} markable windows in the random episodes")


def quality(rs: RewardModel, buf: FeedbackBuffer, keys: np.ndarray, key_rows: np.ndarray) -> dict[str, float]:
    pred = rs.predict(buf.windows)
    target = -buf.counts
    unmarked = buf.counts == 0
    key_pred = rs.predict(keys)
    return {"mse_all": float(np.mean((pred - target) ** 2)),
            "marked_pred": float(key_pred.mean()), "marked_target": float(-buf.counts[key_rows].mean()),
            "marked_abs_err": float(np.mean(np.abs(key_pred + buf.counts[key_rows]))),
            "unmarked_pred": float(pred[unmarked].mean()) if unmarked.any() else float("nan")}


def run_env(name: str, iterations: int, p: int, seed: int) -> dict:
    task = get_task(name)
    codec = WindowCodec(task, task.defaults["l"])
    b0_eps = int(task.defaults.get("b0_episodes", 100))
    trajs = unroll(task, task.defaults.get("env_kwargs"), random_act(task.n_actions, seed), b0_eps, seed, codec,
                   record_frames=False)
    wrng = np.random.default_rng(seed)
    windows = np.concatenate([codec.trajectory_windows(t, wrng) for t in trajs])
    buf = FeedbackBuffer(codec, capacity=len(windows) + (iterations + 1) * p)
    buf.add_initial(windows)
    rng = np.random.default_rng(seed)
    models = {"full": RewardModel(codec.size, seed=seed), "incremental": RewardModel(codec.size, seed=seed)}
    chosen = marks(task, trajs, iterations)
    key_list: list[np.ndarray] = []
    aug_rows: list[int] = []
    rows = []
    for it, (traj, s, e, expl) in enumerate(chosen, start=1):
        aug = augment_mark(traj.states, traj.actions, s, e, expl, codec, p, rng)
        n_before = len(buf)
        stats = buf.add_iteration([aug])
        changed = buf.last_changed
        key_list.append(aug.key_window)
        aug_rows.append(n_before)  # first augmented copy of this mark: carries the mark's M from now on
        keys, key_rows = np.stack(key_list), np.array(aug_rows)
        order = ("full", "incremental") if it % 2 else ("incremental", "full")
        row = {"iteration": it, "buffer": len(buf), "changed": int(len(changed)), "matched": stats["matched"]}
        for mode in order:
            t0 = time.perf_counter()
            fit = models[mode].fit(buf, changed=changed if mode == "incremental" else None)
            row[f"{mode}_s"] = time.perf_counter() - t0
            row[f"{mode}_rows_per_epoch"] = fit.get("n_per_epoch", fit["n"] - round(fit["n"] * 0.2))
            row.update({f"{mode}_{k}": v for k, v in quality(models[mode], buf, keys, key_rows).items()})
        row["speedup"] = row["full_s"] / row["incremental_s"]
        print(name, row, flush=True)
        rows.append(row)
    return {"b0_windows": len(windows), "b0_episodes": b0_eps, "rows": rows}


def main() -> None:
    def extra(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--envs", nargs="+", default=None)
        ap.add_argument("--iterations", type=int, default=None)
        ap.add_argument("--p", type=int, default=10_000)
    a = bench_args(__doc__.splitlines()[0], extra=extra)
    iterations = a.iterations or {"smoke": 2, "reduced": 3, "full": 5}[a.budget]
    if a.budget == "smoke":
        a.p = min(a.p, 500)
    envs = a.envs or ["gridworld", "inventory"]
    configure_torch_threads(1)
    start_machine = machine_info()
    t0 = time.perf_counter()
    out = {name: run_env(name, iterations, a.p, 0) for name in envs}
    tables, targets = [], []
    for name, res in out.items():
        tables.append({
            "title": f"{name}: B⁽⁰⁾ {res['b0_windows']:,} windows ({res['b0_episodes']} random episodes), p = {a.p:,}",
            "columns": ["iteration", "|B|", "changed rows", "full s", "incremental s", "speedup",
                        "rows/epoch full", "rows/epoch incr.", "MSE full", "MSE incr.",
                        "R_s(marked) full", "R_s(marked) incr.", "target", "R_s(unmarked) full",
                        "R_s(unmarked) incr."],
            "rows": [[r["iteration"], r["buffer"], r["changed"], r["full_s"], r["incremental_s"], r["speedup"],
                      r["full_rows_per_epoch"], r["incremental_rows_per_epoch"], r["full_mse_all"],
                      r["incremental_mse_all"], r["full_marked_pred"], r["incremental_marked_pred"],
                      r["full_marked_target"], r["full_unmarked_pred"], r["incremental_unmarked_pred"]]
                     for r in res["rows"]]})
        last = res["rows"][-1]
        targets.append({"item": f"{name}: incremental / full refit time at the last round (|B| = {last['buffer']:,})",
                        "target": "faster, same quality", "measured": round(1 / last["speedup"], 3), "met": None,
                        "note": f"MSE {last['incremental_mse_all']:.4f} vs {last['full_mse_all']:.4f}; "
                                f"R_s(marked) {last['incremental_marked_pred']:.2f} vs {last['full_marked_pred']:.2f} "
                                f"(target {last['full_marked_target']:.2f})"})
    write_result(NAME, {
        "title": "R_s refit: full (reference) vs incremental (changed rows + rehearsal), same marks",
        "budget": a.budget, "seconds": time.perf_counter() - t0, "machine": start_machine,
        "config": {"p": a.p, "iterations": iterations, "epochs": 20, "batch": 512, "torch_threads": 1,
                   "rehearsal": "max(1 × changed, 4096) unchanged rows per epoch"},
        "envs": out, "tables": tables, "targets": targets,
        "notes": ["Both models start from the same seed and see the same buffer; the incremental one does a full "
                  "first fit (nothing to rehearse against yet), so round 1 times are equal by construction.",
                  "`changed` = rows appended this round (A(T)) + existing rows whose M Algorithm 1 incremented."],
    }, a.out)


if __name__ == "__main__":
    main()
