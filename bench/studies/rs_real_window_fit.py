"""How hard does R_s penalise the *real* behaviour the user marked? GridWorld, one spin marked twice.

The GridWorld user marks 4 turns on the spot with an action explanation, so the augmented copies keep
the 4 turns and draw every state at random. Shaping, however, meets the real spinning windows (the
same cell, the orientation cycling). This script replays the paper's first two feedback rounds
(the same 4-turn window marked in two iterations, R_s refitted after each as in the loop) and reports
R_s on the marked window itself (target −1, then −2), on real 4-step windows without 4 turns
(target 0), and the shaping term λ·Σ_L R_s per step along a spinning episode and along random-walk
episodes that reach the goal. Variants of B⁽⁰⁾ (100 random-policy episodes):

- ``all L`` (ours): every window of every length 1..l at every step (negatives for every L);
- ``L = l only``: one window of length l per step, so no real 4-step window is in B⁽⁰⁾.

and raw vs scaled R_s inputs. One fit per mark, 20 epochs (the reference's).

    python bench/studies/rs_real_window_fit.py          # ~2–4 min on 2 cores; writes bench/results/rs_real_window_fit.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # bench/, for report
import report  # noqa: E402
from iters.core.augment import augment_mark
from iters.core.buffer import FeedbackBuffer
from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.explanations import ActionExplanation
from iters.core.reward_model import RewardModel, configure_torch_threads
from iters.core.simulated_users import GRID_TURN, _reached_goal
from iters.core.summary import random_act, unroll

LMBDA = 0.1


def step_shaping(rs: RewardModel, codec: WindowCodec, traj, rng: np.random.Generator,
                 lmbda: float = LMBDA) -> np.ndarray:
    """λ·Σ_{L=1..l} R_s(suffix window of length L ending at t), per step t of one trajectory."""
    T = len(traj.actions)
    starts, lens, owner = [], [], []
    for t in range(T):
        for L in range(1, min(codec.l, t + 1) + 1):
            starts.append(t - L + 1)
            lens.append(L)
            owner.append(t)
    w = codec.segment_windows(traj.states, traj.actions, np.array(starts), np.array(lens), rng)
    return lmbda * np.bincount(np.array(owner), weights=rs.predict(w), minlength=T)


def variant(b0_lengths: str, scaled: bool, seed: int, p: int) -> dict:
    task = get_task("gridworld")
    codec = WindowCodec(task, 5)
    rng = np.random.default_rng(seed)
    b0 = unroll(task, {}, random_act(task.n_actions, seed), 100, 1000 + seed, codec, record_frames=False)
    lens = None if b0_lengths == "all L" else [codec.l]
    buf = FeedbackBuffer(codec)
    buf.add_initial(np.concatenate([codec.trajectory_windows(t, rng, lens) for t in b0]))
    spin = unroll(task, {}, lambda obs: np.full(len(obs), GRID_TURN), 1, 2000 + seed, codec, record_frames=False)[0]
    goal_walks = [t for t in unroll(task, {}, random_act(task.n_actions, seed + 1), 200, 3000 + seed, codec,
                                    record_frames=False) if _reached_goal(t)][:20]
    # real 4-step windows of random-policy episodes that are not 4 turns (the behaviour the user did not mark)
    real4 = []
    for t in b0[:30]:
        acts = np.asarray(t.actions)
        s = np.array([i for i in range(len(acts) - 3) if not np.all(acts[i:i + 4] == GRID_TURN)])
        if s.size:
            real4.append(codec.segment_windows(t.states, t.actions, s, np.full(s.size, 4), rng))
    real4 = np.concatenate(real4)
    rs = RewardModel(codec.size, seed=seed, input_bounds=codec.bounds() if scaled else None)
    rounds = []
    for r in (1, 2):
        mark = augment_mark(spin.states, spin.actions, 4 * r, 4 * r + 3, ActionExplanation(), codec, p, rng)
        stats = buf.add_iteration([mark])
        t0 = time.perf_counter()
        fit = rs.fit(buf)
        shaping_spin = step_shaping(rs, codec, spin, rng)
        shaping_goal = np.concatenate([step_shaping(rs, codec, t, rng) for t in goal_walks]) if goal_walks else []
        rounds.append({
            "round": r, "target_marked": -float(stats["mark_counts"][0]), "fit_s": time.perf_counter() - t0,
            "train_mse": fit.get("train_loss"), "b0_matched": stats["matched"],
            "rs_marked_window": float(rs.predict(mark.key_window[None])[0]),
            "rs_augmented": float(rs.predict(mark.windows[:512]).mean()),
            "rs_real_4step_unmarked": float(rs.predict(real4).mean()),
            "shaping_per_step_spinning": float(np.mean(shaping_spin[4:])),
            "shaping_per_step_goal_walks": float(np.mean(shaping_goal)) if len(shaping_goal) else None,
        })
    return {"b0_lengths": b0_lengths, "inputs": "scaled" if scaled else "raw", "seed": seed,
            "b0_windows": int((buf.counts == 0).sum() + rounds[-1]["b0_matched"]), "rounds": rounds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--p", type=int, default=10000)
    ap.add_argument("--out", default=str(report.RESULTS_DIR))
    a = ap.parse_args()
    configure_torch_threads(1)
    t0 = time.perf_counter()
    machine = report.machine_info()
    rows = []
    for b0_lengths in ("all L", "L = l only"):
        for scaled in (False, True):
            for seed in a.seeds:
                rows.append(variant(b0_lengths, scaled, seed, a.p))
                r2 = rows[-1]["rounds"][-1]
                print(f"{b0_lengths:10s} {rows[-1]['inputs']:6s} seed {seed}: R_s(marked) {r2['rs_marked_window']:+.2f} "
                      f"(target {r2['target_marked']:+.0f}), real unmarked 4-step {r2['rs_real_4step_unmarked']:+.2f}, "
                      f"shaping/step spin {r2['shaping_per_step_spinning']:+.3f} goal walks "
                      f"{r2['shaping_per_step_goal_walks']:+.3f}", flush=True)
    res = {"name": "rs_real_window_fit", "title": __doc__.splitlines()[0], "machine": machine,
           "seconds": time.perf_counter() - t0, "config": {"p": a.p, "lmbda": LMBDA, "seeds": a.seeds, "epochs": 20},
           "budget": "n/a", "command": "python bench/studies/rs_real_window_fit.py", "rows": rows}
    res["tables"] = [{
        "title": "after the 2nd mark of the same spin (targets: marked −2, unmarked 0); λ = 0.1",
        "columns": ["B⁽⁰⁾", "inputs", "seed", "R_s(marked window) after 1st / 2nd", "R_s(augmented)",
                    "R_s(real unmarked 4-step)", "shaping/step spinning", "shaping/step goal walks", "fit s"],
        "rows": [[r["b0_lengths"], r["inputs"], r["seed"],
                  f"{r['rounds'][0]['rs_marked_window']:+.2f} / {r['rounds'][1]['rs_marked_window']:+.2f}",
                  round(r["rounds"][1]["rs_augmented"], 2), round(r["rounds"][1]["rs_real_4step_unmarked"], 2),
                  round(r["rounds"][1]["shaping_per_step_spinning"], 3),
                  round(r["rounds"][1]["shaping_per_step_goal_walks"] or 0.0, 3),
                  round(r["rounds"][1]["fit_s"], 1)] for r in rows]}]
    out = Path(a.out) / "rs_real_window_fit.json"
    out.write_text(json.dumps(res, indent=1))
    print(out)


if __name__ == "__main__":
    main()
