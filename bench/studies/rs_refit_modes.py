"""R_s refit: the default incremental refit vs the reference's full refit, side by side on the same marks.

For each env: B⁽⁰⁾ exactly as the product builds it (``loop.init_run`` with the env's defaults: episodes,
window lengths, rule scope), then ``--iterations`` feedback rounds of one simulated-user-style mark each
(GridWorld: the same 4-turn spin marked again, action explanation; Inventory: 7 days with > 5 orders,
rule ``COUNT(action > 0) > 5``), augmented p times and added by Algorithm 1. Two R_s follow the same
buffer, each built as ``loop.apply_feedback`` builds it for its mode (``reward_model.new_reward_model``);
the two fits of a round run back to back (alternating which goes first) so they see the same load.
Quality after each refit, for both: the figures an iteration reports (R_s of the marked window, of its
augmented copies and of unmarked windows; validation loss) and the MSE against −M over all of B.

    python bench/studies/rs_refit_modes.py --budget reduced     # GridWorld + Inventory, 3 feedback rounds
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
    import tempfile

    from iters.core import loop
    from iters.core.reward_model import new_reward_model, refit_threads

    with tempfile.TemporaryDirectory() as wd:
        cfg = loop.RunConfig(env=name, workdir=wd, p=p, seed=seed)
        c = cfg.resolved()
        task = get_task(name)
        codec = WindowCodec(task, c.l)
        loop.init_run(cfg)
        buf = FeedbackBuffer.load(Path(wd) / "feedback" / "iter_0" / "buffer.npz", codec)
    b0 = len(buf)
    trajs = unroll(task, c.env_kwargs, random_act(task.n_actions, seed + 99), 300, seed + 99, codec,
                   record_frames=False)
    chosen = marks(task, trajs, iterations)
    if name == "gridworld":  # its simulated user marks the same kind of spin again
        chosen = [chosen[0]] * iterations
    rng = np.random.default_rng(seed)
    # each arm as a run with that rs_fit would build it (input scaling: the env's default for the mode)
    scaled = {mode: cfg.replace(rs_fit=mode).resolved().rs_scale_inputs for mode in ("full", "incremental")}
    models = {mode: new_reward_model(codec.size, mode, seed, codec.bounds() if scaled[mode] else None)
              for mode in ("full", "incremental")}
    key_list: list[np.ndarray] = []
    aug_rows: list[int] = []
    rows = []
    for it, (traj, s, e, expl) in enumerate(chosen, start=1):
        aug = augment_mark(traj.states, traj.actions, s, e, expl, codec, p, rng, c.noise_std, c.rule_scope)
        n_before = len(buf)
        stats = buf.add_iteration([aug])
        changed = buf.last_changed
        key_list.append(aug.key_window)
        aug_rows.append(n_before)  # first augmented copy of this mark: carries the mark's M from now on
        keys, key_rows = np.stack(key_list), np.array(aug_rows)
        order = ("full", "incremental") if it % 2 else ("incremental", "full")
        row = {"iteration": it, "buffer": len(buf), "changed": int(len(changed)), "matched": stats["matched"]}
        for mode in order:
            threads = configure_torch_threads(refit_threads())
            t0 = time.perf_counter()
            fit = models[mode].fit(buf, changed=changed if mode == "incremental" else None)
            row[f"{mode}_s"] = time.perf_counter() - t0
            configure_torch_threads(1)
            rs = models[mode]
            row[f"{mode}_threads"] = threads
            row[f"{mode}_epochs"] = fit["epochs"]
            row[f"{mode}_rows"] = fit["rows_trained"]
            row[f"{mode}_val"] = fit["val_loss"]
            row[f"{mode}_aug"] = float(rs.predict(aug.windows[:256]).mean())
            row.update({f"{mode}_{k}": v for k, v in quality(rs, buf, keys, key_rows).items()})
        row["speedup"] = row["full_s"] / row["incremental_s"]
        print(name, row, flush=True)
        rows.append(row)
    return {"b0_windows": b0, "b0_episodes": c.b0_episodes, "b0_layout": c.b0_windows,
            "rule_scope": c.rule_scope, "scaled_inputs": scaled, "rows": rows}


def within_tolerance(r: dict) -> tuple[bool, str]:
    """The incremental refit is at least as close to the targets as the full one, within a margin:
    R_s of the marked / augmented windows no further from −M than the full fit's + 0.1, unmarked windows
    no further from 0 than max(0.05, the full fit's), MSE over B ≤ 1.25 × the full fit's + 0.005."""
    target = r["full_marked_target"]
    checks = {
        "marked": abs(r["incremental_marked_pred"] - target) <= abs(r["full_marked_pred"] - target) + 0.1,
        "augmented": abs(r["incremental_aug"] - target) <= abs(r["full_aug"] - target) + 0.1,
        "unmarked": abs(r["incremental_unmarked_pred"]) <= max(0.05, abs(r["full_unmarked_pred"])),
        "mse": r["incremental_mse_all"] <= 1.25 * r["full_mse_all"] + 0.005,
    }
    return all(checks.values()), ", ".join(k for k, ok in checks.items() if not ok) or "all within"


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
            "title": f"{name}: B⁽⁰⁾ {res['b0_windows']:,} windows ({res['b0_episodes']} random episodes, "
                     f"'{res['b0_layout']}' windows, rule scope '{res['rule_scope']}'), p = {a.p:,}; R_s inputs "
                     f"{'scaled' if res['scaled_inputs']['incremental'] else 'raw'} (incremental), raw (full)",
            "columns": ["iteration", "|B|", "changed rows", "full s", "incremental s", "speedup",
                        "epochs full / incr.", "rows trained full / incr.", "threads", "val loss full / incr.",
                        "MSE(B) full / incr.", "R_s(marked) full / incr.", "R_s(augmented) full / incr.",
                        "target", "R_s(unmarked) full / incr.", "within tolerance"],
            "rows": [[r["iteration"], r["buffer"], r["changed"], r["full_s"], r["incremental_s"], r["speedup"],
                      f"{r['full_epochs']} / {r['incremental_epochs']}",
                      f"{r['full_rows']:,} / {r['incremental_rows']:,}", r["incremental_threads"],
                      f"{r['full_val']:.4f} / {r['incremental_val']:.4f}",
                      f"{r['full_mse_all']:.4f} / {r['incremental_mse_all']:.4f}",
                      f"{r['full_marked_pred']:.3f} / {r['incremental_marked_pred']:.3f}",
                      f"{r['full_aug']:.3f} / {r['incremental_aug']:.3f}", r["full_marked_target"],
                      f"{r['full_unmarked_pred']:.4f} / {r['incremental_unmarked_pred']:.4f}",
                      within_tolerance(r)[1]] for r in res["rows"]]})
        ok = [within_tolerance(r)[0] for r in res["rows"]]
        speed = [r["speedup"] for r in res["rows"]]
        targets.append({"item": f"{name}: incremental refit within tolerance of the full refit, every round",
                        "target": "all rounds", "measured": f"{sum(ok)} of {len(ok)}", "met": all(ok),
                        "note": within_tolerance.__doc__.split(":", 1)[1].strip().replace("\n", " ")})
        targets.append({"item": f"{name}: full / incremental refit time, median over rounds",
                        "target": "faster", "measured": round(float(np.median(speed)), 2),
                        "met": bool(np.median(speed) > 1),
                        "note": f"per round {', '.join(f'{x:.1f}' for x in speed)}"})
    write_result(NAME, {
        "title": "R_s refit: the default incremental refit vs the reference's full refit, same marks",
        "budget": a.budget, "seconds": time.perf_counter() - t0, "machine": start_machine,
        "config": {"p": a.p, "iterations": iterations, "batch": 512,
                   "full": "RMSprop lr 1e-3, raw inputs, 20 epochs over all of B",
                   "incremental": "Adam lr 3e-3, RefitPlan() defaults, inputs as the env's default",
                   "threads": "reward_model.refit_threads() for both"},
        "envs": out, "tables": tables, "targets": targets,
        "notes": ["Both models see the same buffer; each is built and refitted as loop.apply_feedback does for its "
                  "rs_fit mode.",
                  "`changed` = rows appended this round (A(T)) + existing rows whose M Algorithm 1 incremented."],
    }, a.out)


if __name__ == "__main__":
    main()
