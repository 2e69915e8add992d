"""When did the published GridWorld user mark? A check of the summary pool size against the reference.

The GridWorld user marks only when no summary trajectory reaches the goal. The summary is the top m = 10
of ``summary_episodes`` unrolled episodes (ours: 50; the paper does not give the pool size). If the
policy reaches the goal with probability g (the iteration's evaluated goal rate), a pool of N episodes
holds no goal episode with probability (1 − g)^N. This script bins the published iterations by goal
rate, counts marked and unmarked ones, and gives the log-likelihood of the marks under each N; our
own paper-budget run (``bench/results/repro-gridworld-paper``) is binned the same way.

    python bench/studies/reference_mark_pattern.py      # writes bench/results/reference_mark_pattern.json
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Iterable

import numpy as np

from iters.core.reproduce import reference_dir

ROOT = Path(__file__).resolve().parents[2]
BINS = (0.0, 0.05, 0.1, 0.2, 0.4, 1.01)  # goal == 0 is its own bin, then [lo, hi)
POOLS = (1, 5, 10, 20, 30, 50, 100, 200)


def _bin(g: float) -> str:
    if g == 0:
        return "0"
    for lo, hi in zip(BINS, BINS[1:]):
        if lo <= g < hi:
            return f"[{lo:g}, {min(hi, 1):g})"
    return "1"


def pattern(pairs: Iterable[tuple[float, bool]]) -> dict:
    """Marked/unmarked iterations per goal-rate bin and the log-likelihood of the marks per pool size."""
    pairs = list(pairs)
    g = np.array([p[0] for p in pairs], dtype=float)
    marked = np.array([p[1] for p in pairs], dtype=bool)
    labels = ["0"] + [_bin(lo if lo > 0 else 1e-9) for lo in BINS[:-1]]
    bins: dict[str, dict[str, int]] = {b: {"unmarked": 0, "marked": 0} for b in labels}
    for gi, mi in zip(g, marked):
        bins[_bin(float(gi))]["marked" if mi else "unmarked"] += 1
    loglik = {}
    for n in POOLS:
        p = np.clip((1.0 - g) ** n, 1e-6, 1 - 1e-6)
        loglik[str(n)] = float(np.sum(np.where(marked, np.log(p), np.log1p(-p))))
    best = max(loglik, key=loglik.get)
    return {"iterations": len(pairs), "marks": int(marked.sum()), "by_goal_rate": bins,
            "loglik_by_pool": loglik, "best_pool": int(best)}


def published(variant: str) -> dict[str, dict]:
    path = reference_dir() / "gridworld" / variant / "IRS.csv"
    rows = list(csv.DictReader(open(path)))
    out = {"all λ": pattern((float(r["goal"]), float(r["feedback"]) > 0) for r in rows)}
    for lm in sorted({r["lmbda"] for r in rows}, key=float):
        out[f"λ={float(lm):g}"] = pattern((float(r["goal"]), float(r["feedback"]) > 0)
                                           for r in rows if r["lmbda"] == lm)
    return out


def ours(results: Path) -> dict | None:
    path = results / "metrics.json"
    if not path.exists():
        return None
    rows = [r for r in json.loads(path.read_text()) if r["method"] == "ITERS"]
    return pattern((float(r["goal"]), int(r.get("feedback") or 0) > 0) for r in rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ours", default=str(ROOT / "bench" / "results" / "repro-gridworld-paper"))
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "reference_mark_pattern.json"))
    args = ap.parse_args()
    res = {"name": "reference_mark_pattern",
           "model": "P(mark | goal rate g) = (1 - g)^N for a summary pool of N episodes",
           "published": {v: published(v) for v in ("best_summary_expl", "rand_summary_expl")},
           "ours_paper_budget": ours(Path(args.ours))}
    res["title"] = "When did the published GridWorld user mark? Summary pool size vs the published marks"
    res["budget"] = "n/a (analysis of recorded results)"
    res["command"] = "python bench/studies/reference_mark_pattern.py"
    sets = [("published best_summary_expl", res["published"]["best_summary_expl"]["all λ"]),
            ("published best_summary_expl λ=0.1", res["published"]["best_summary_expl"].get("λ=0.1")),
            ("published rand_summary_expl", res["published"]["rand_summary_expl"]["all λ"]),
            ("ours, paper budget", res["ours_paper_budget"])]
    sets = [(n, d) for n, d in sets if d]
    bins = list(sets[0][1]["by_goal_rate"])
    res["tables"] = [
        {"title": "iterations marked / unmarked by the iteration's evaluated goal rate",
         "columns": ["set", *[f"goal {b}" for b in bins], "marks / iterations"],
         "rows": [[n, *[f"{d['by_goal_rate'][b]['marked']} / {d['by_goal_rate'][b]['unmarked']}" for b in bins],
                   f"{d['marks']} / {d['iterations']}"] for n, d in sets]},
        {"title": "log-likelihood of the marks if the summary is drawn from a pool of N episodes",
         "columns": ["set", *[f"N={n}" for n in POOLS], "best N"],
         "rows": [[n, *[round(d["loglik_by_pool"][str(k)], 1) for k in POOLS], d["best_pool"]] for n, d in sets]}]
    res["notes"] = ["The published best-summary marks fall almost only on iterations with goal rate 0 (41 of 54) and "
                    "fit a pool of 30–50 episodes (ours: 50); a pool of 10 would have marked 1 in 3 iterations at "
                    "goal 0.1–0.2, where the published user marked 1 in 61. The random-summary variant fits N = 10 "
                    "(10 random episodes shown). So the summary pool does not explain our GridWorld gap."]
    Path(args.out).write_text(json.dumps(res, indent=1))
    for name, d in (("published best_summary_expl", res["published"]["best_summary_expl"]["all λ"]),
                    ("published rand_summary_expl", res["published"]["rand_summary_expl"]["all λ"]),
                    ("ours (paper budget)", res["ours_paper_budget"])):
        if d is None:
            continue
        print(f"{name}: {d['marks']} marks in {d['iterations']} iterations; best pool N = {d['best_pool']}")
        for b, c in d["by_goal_rate"].items():
            print(f"   goal {b:>12}: marked {c['marked']:3d}  unmarked {c['unmarked']:3d}")
        print("   log-lik:", {k: round(v, 1) for k, v in d["loglik_by_pool"].items()})


if __name__ == "__main__":
    main()
