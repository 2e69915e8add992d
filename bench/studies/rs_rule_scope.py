"""What one Inventory rule mark teaches R_s, with the rule read on the marked steps or on the whole window.

The Inventory user marks a 7-day window with more than 5 orders and explains it with the rule
``COUNT(action > 0) > 5``. Where the rule is evaluated decides which stored windows Algorithm 1 marks:

- ``marked`` (ours so far): windows of length 7 whose 7 steps satisfy the rule;
- ``window`` (the reference's: its rule check reads every action column, random padding included,
  whatever the window's length): also shorter windows whose padding completes the pattern.

This script builds B⁽⁰⁾ as the reference does (2000 random-policy episodes, windows of every length
1..7), marks the same real violating week once and then again (R_s refitted after each, 20 epochs),
and reports the shaping term λ·Σ_{L=1..7} R_s per day along three fixed policies: order every day
(violates from day 6), order 5 days of 7 (never violates) and order every other day. R_true's
penalty is −10 per violating day. λ = 0.5 (the paper's best).

    python bench/studies/rs_rule_scope.py          # ~6-10 min on 2 cores; writes bench/results/rs_rule_scope.json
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
from iters.core.explanations import RuleExplanation
from iters.core.reward_model import RewardModel, configure_torch_threads
from iters.core.simulated_users import INVENTORY_RULE
from iters.core.summary import random_act, unroll
from rs_real_window_fit import step_shaping

LMBDA = 0.5
BUY = 1  # action id of the smallest order (10 items)


def pattern_policy(pattern: list[int]):
    """Order (action BUY) on the days where the repeating pattern has a 1; the day counts per env."""
    day: dict[int, int] = {}

    def act(obs: np.ndarray) -> np.ndarray:
        out = np.empty(len(obs), dtype=np.int64)
        for i in range(len(obs)):
            d = day.get(i, 0)
            out[i] = BUY if pattern[d % len(pattern)] else 0
            day[i] = d + 1
        return out
    return act


def policies(task, seed: int) -> dict[str, list]:
    pats = {"every day": [1], "5 of 7 days": [1, 1, 1, 1, 1, 0, 0], "every other day": [1, 0]}
    return {name: unroll(task, {}, pattern_policy(p), 1, 5000 + seed, 7, n_envs=1, record_frames=False)
            for name, p in pats.items()}


def variant(scope: str, seed: int, p: int, b0_episodes: int) -> dict:
    task = get_task("inventory")
    codec = WindowCodec(task, 7)
    rng = np.random.default_rng(seed)
    b0 = unroll(task, {}, random_act(task.n_actions, seed), b0_episodes, 1000 + seed, codec, record_frames=False)
    buf = FeedbackBuffer(codec, rule_scope=scope)
    buf.add_initial(np.concatenate([codec.trajectory_windows(t, rng) for t in b0]))
    trajs = policies(task, seed)
    daily = trajs["every day"][0]
    rs = RewardModel(codec.size, seed=seed)
    rounds = []
    for r in (1, 2):
        mark = augment_mark(daily.states, daily.actions, 0, 6, RuleExplanation(INVENTORY_RULE), codec, p, rng,
                            rule_scope=scope)
        stats = buf.add_iteration([mark])
        t0 = time.perf_counter()
        fit = rs.fit(buf)
        row = {"round": r, "target_marked": -float(stats["mark_counts"][0]), "fit_s": time.perf_counter() - t0,
               "train_mse": fit.get("train_loss"), "b0_matched": stats["matched"], "buffer": len(buf),
               "rs_marked_window": float(rs.predict(mark.key_window[None])[0])}
        for name, ts in trajs.items():
            sh = step_shaping(rs, codec, ts[0], rng, LMBDA)
            row[f"shaping_{name}"] = float(sh.mean())
            row[f"shaping_{name}_per_day"] = [round(float(x), 2) for x in sh]
        rounds.append(row)
    return {"scope": scope, "seed": seed, "b0_size": int((buf.counts == 0).sum() + rounds[-1]["b0_matched"]),
            "rounds": rounds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--p", type=int, default=10000)
    ap.add_argument("--b0-episodes", type=int, default=2000)
    ap.add_argument("--out", default=str(report.RESULTS_DIR))
    a = ap.parse_args()
    configure_torch_threads(1)
    t0 = time.perf_counter()
    rows = []
    for scope in ("marked", "window"):
        for seed in a.seeds:
            rows.append(variant(scope, seed, a.p, a.b0_episodes))
            for r in rows[-1]["rounds"]:
                print(f"{scope:6s} seed {seed} mark {r['round']}: R_s(marked) {r['rs_marked_window']:+.2f} "
                      f"(target {r['target_marked']:+.0f}), B⁽⁰⁾ matched {r['b0_matched']}, shaping/day: "
                      + ", ".join(f"{k[8:]} {v:+.2f}" for k, v in r.items()
                                  if k.startswith("shaping_") and not k.endswith("_per_day")), flush=True)
    res = {"name": "rs_rule_scope", "title": __doc__.splitlines()[0], "machine": report.machine_info(),
           "seconds": time.perf_counter() - t0,
           "config": {"p": a.p, "lmbda": LMBDA, "seeds": a.seeds, "epochs": 20, "b0_episodes": a.b0_episodes},
           "budget": "n/a", "command": "python bench/studies/rs_rule_scope.py", "rows": rows}
    res["tables"] = [{
        "title": "shaping λ·Σ_L R_s per day after the 1st / 2nd mark of the same week (R_true: −10 per violating day)",
        "columns": ["rule scope", "seed", "B⁽⁰⁾ windows matched by mark 1", "R_s(marked week) after 1st / 2nd",
                    "order every day", "order 5 of 7 days", "order every other day", "fit s"],
        "rows": [[r["scope"], r["seed"], r["rounds"][0]["b0_matched"],
                  f"{r['rounds'][0]['rs_marked_window']:+.2f} / {r['rounds'][1]['rs_marked_window']:+.2f}",
                  *(f"{r['rounds'][0]['shaping_' + k]:+.2f} / {r['rounds'][1]['shaping_' + k]:+.2f}"
                    for k in ("every day", "5 of 7 days", "every other day")),
                  round(r["rounds"][1]["fit_s"], 1)] for r in rows]}]
    out = Path(a.out) / "rs_rule_scope.json"
    out.write_text(json.dumps(res, indent=1))
    print(out)


if __name__ == "__main__":
    main()
