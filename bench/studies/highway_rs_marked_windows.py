"""Why Highway's marks move R_s so little on the windows the agent produces, and what augmentation would.

The Highway user marks 5-step windows with ≥ 3 lane changes and explains them with the feature ``y``. The
product's augmentation (the reference's) keeps ``y`` and draws every other element of each of the p copies
uniformly within its bounds, so R_s is taught "−M" on windows whose other vehicles sit anywhere at random,
and "0" on the real B⁽⁰⁾ windows, which all look like traffic. This study takes a finished (or stopped)
``iters reproduce`` run of Highway and reports, per iteration:

- ``run``: the run's own R_s (``feedback/iter_i/rs.pt``) on the iteration's real marked windows, on their
  augmented copies, on unmarked B⁽⁰⁾ windows, and the shaping term λ·Σ_L R_s per step along the iteration's
  summary trajectories inside and outside the marked windows (what the agent is actually told);
- the same marks replayed from B⁽⁰⁾ (the run's own marks: the agent is not retrained), R_s refit after each
  iteration with the run's settings, the same figures, in three arms (each with its own random stream):
  ``context``, augmentation that keeps ``y`` and takes every other element from a real B⁽⁰⁾ window of the
  same length; ``context Δy``, the same real windows with the mark's lane *changes* (its per-step Δy) applied
  from each window's own first ``y``, so the copies differ from real driving only by the changes;
  ``rule: actions``, each mark
  explained by ``COUNT(action == lane_left OR action == lane_right) >= 3`` (the product's rule augmentation
  and Algorithm 1, which also counts every stored window that satisfies the rule). A mark whose steps do not
  satisfy the rule is left out of that arm (counted). (A rule on ``delta(y)`` holds on few of the user's
  windows: ``delta`` at a window's first step looks before the window, so the last of its changes is missed.)

    python bench/studies/highway_rs_marked_windows.py --run runs/reproduce/highway-l2-s0-k10000-n50-ev30-e4 --upto 12

Writes ``bench/results/highway_rs_marked_windows.json``.
"""
from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # bench/, for report
import report  # noqa: E402
from iters.core.augment import AugmentedMark  # noqa: E402
from iters.core.augment import MarkRejected, augment_marks  # noqa: E402
from iters.core.buffer import FeedbackBuffer  # noqa: E402
from iters.core.explanations import RuleExplanation  # noqa: E402
from iters.core.loop import RunConfig, _augment, _cfg  # noqa: E402
from iters.core.marks import marks_on  # noqa: E402
from iters.core.metrics import lane_change_flags, window_counts  # noqa: E402
from iters.core.reward_model import RefitPlan, RewardModel, configure_torch_threads, new_reward_model  # noqa: E402
from iters.core.run_dir import RunDir  # noqa: E402
from iters.core.shaping import trajectory_shaping  # noqa: E402
from iters.core.simulated_users import HIGHWAY_MIN_CHANGES, HIGHWAY_WINDOW, HIGHWAY_Y_INDEX  # noqa: E402

UNMARKED_ROWS = 2048
AUGMENTED_ROWS = 256
RULES = {"rule: actions": "COUNT(action == lane_left OR action == lane_right) >= 3"}
ARMS = ("run", "context", "context Δy", *RULES)
FIGURES = {"rs_marked": "R_s marked", "rs_augmented": "R_s augmented", "rs_unmarked_b0": "R_s unmarked B⁽⁰⁾",
           "shaping_in_marked_steps": "λΣR_s per marked step", "shaping_other_steps": "λΣR_s per other step",
           "shaping_marked_minus_other": "marked − other step"}


def _real_windows(aug: AugmentedMark, b0: np.ndarray, rng: np.random.Generator) -> tuple[int, np.ndarray]:
    """The mark's length L and p random real B⁽⁰⁾ windows of that length (copies, to be overwritten)."""
    L = int(round(float(aug.key_window[-1])))
    pool = b0[np.flatnonzero(np.rint(b0[:, -1]) == L)]
    return L, pool[rng.integers(0, len(pool), size=len(aug.windows))].copy()


def context_augment(aug: AugmentedMark, codec: Any, b0: np.ndarray, rng: np.random.Generator,
                    noise_std: float) -> AugmentedMark:
    """The mark's p copies with its important elements (y, the length) on real B⁽⁰⁾ windows of its length."""
    key = aug.key_window
    L, out = _real_windows(aug, b0, rng)
    mask = codec.important_mask(aug.explanation, L)
    out[:, mask] = key[mask]
    noisy = mask & codec.continuous
    if noise_std > 0 and noisy.any():
        out[:, noisy] += rng.normal(0.0, noise_std, size=(len(out), int(noisy.sum()))).astype(np.float32)
    return AugmentedMark(windows=out, explanation=aug.explanation, key_window=key)


def context_dy_augment(aug: AugmentedMark, codec: Any, b0: np.ndarray, rng: np.random.Generator,
                       noise_std: float) -> AugmentedMark:
    """The mark's p copies as real B⁽⁰⁾ windows of its length whose ego ``y`` makes the mark's lane *changes*
    (its per-step Δy) from the window's own first ``y``, clipped to the road: the lanes are the context's."""
    key = aug.key_window
    L, out = _real_windows(aug, b0, rng)
    y_cols = np.arange(L + 1) * codec.d + HIGHWAY_Y_INDEX
    y = out[:, y_cols[:1]] + (key[y_cols] - key[y_cols[0]])[None, :]
    if noise_std > 0:
        y += rng.normal(0.0, noise_std, size=y.shape).astype(np.float32)
    out[:, y_cols] = np.clip(y, codec.lows[HIGHWAY_Y_INDEX], codec.highs[HIGHWAY_Y_INDEX])
    return AugmentedMark(windows=out, explanation=aug.explanation, key_window=key)


def figures(rs: RewardModel, task: Any, c: RunConfig, aug: list[AugmentedMark], marks: list[Any],
            trajs: list[Any], unmarked: np.ndarray) -> dict[str, float]:
    """R_s on the marked windows (``aug``'s key windows), their copies and ``unmarked`` windows; the shaping per
    step along ``trajs`` inside and outside the user's ``marks``."""
    inside, outside = [], []
    for t_idx, traj in enumerate(trajs):
        per_step = trajectory_shaping(task, c.l, rs, c.lmbda, np.asarray(traj.states), np.asarray(traj.actions))
        marked = np.zeros(len(per_step), dtype=bool)
        for m in marks:
            if m[0] is traj:
                marked[int(m[1]):int(m[2]) + 1] = True
        inside.append(per_step[marked])
        outside.append(per_step[~marked])
    ins, outs = np.concatenate(inside) if inside else np.zeros(0), np.concatenate(outside) if outside else np.zeros(0)
    gap = float(ins.mean() - outs.mean()) if len(ins) and len(outs) else None
    return {"rs_marked": float(rs.predict(np.stack([a.key_window for a in aug])).mean()),
            "rs_augmented": float(np.mean([rs.predict(a.windows[:AUGMENTED_ROWS]).mean() for a in aug])),
            "rs_unmarked_b0": float(rs.predict(unmarked).mean()) if len(unmarked) else None,
            "shaping_in_marked_steps": float(ins.mean()) if len(ins) else None,
            "shaping_other_steps": float(outs.mean()) if len(outs) else None,
            "shaping_marked_minus_other": gap}


def lane_change_windows(trajs: list[Any]) -> list[float]:
    """Share of the summary's 5-step windows with 0, 1, 2 and ≥ 3 lane changes (the user marks ≥ 3)."""
    counts = np.concatenate([window_counts(lane_change_flags(np.asarray(t.states)[:, HIGHWAY_Y_INDEX]), HIGHWAY_WINDOW)
                             for t in trajs if len(t.actions)])
    return [float(np.mean(counts == n)) for n in range(HIGHWAY_MIN_CHANGES)] + [float(np.mean(counts >= HIGHWAY_MIN_CHANGES))]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, help="an iters reproduce run directory of Highway")
    ap.add_argument("--upto", type=int, default=10, help="iterations to replay in the other arms")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    wd = Path(a.run)
    cfg = RunConfig.model_validate({**json.loads((wd / "config.json").read_text()), "workdir": str(wd)})
    c, task, codec, _ = _cfg(cfg)
    configure_torch_threads(1)
    user = task.user(c.simulated_user)
    b0 = FeedbackBuffer.load(wd / "feedback/iter_0/buffer.npz", codec)
    b0_windows = b0.windows.copy()
    unmarked = b0_windows[:UNMARKED_ROWS]
    bufs = {arm: FeedbackBuffer.load(wd / "feedback/iter_0/buffer.npz", codec) for arm in ARMS[1:]}
    for arm in RULES:
        bufs[arm].rule_scope = c.rule_scope
    models: dict[str, RewardModel | None] = {arm: None for arm in ARMS[1:]}
    rngs = {arm: np.random.default_rng([20261225, j]) for j, arm in enumerate(ARMS)}  # arms independent
    rows: list[list[Any]] = []
    per_iteration: list[dict[str, Any]] = []
    last = max((i for i in range(1, c.n + 1) if (wd / f"feedback/iter_{i}/result.json").exists()), default=0)
    changes_rows = []
    for i in range(1, last + 1):  # how the agent changes lanes, every iteration of the run
        trajs = pickle.loads(RunDir(wd).summary(i).read_bytes())
        changes_rows.append([i, len(marks_on(trajs, user(trajs, c.l))), *lane_change_windows(trajs)])
    for i in range(1, min(a.upto, last) + 1):
        trajs = pickle.loads(RunDir(wd).summary(i).read_bytes())
        marks = marks_on(trajs, user(trajs, c.l))
        recorded = json.loads((wd / f"feedback/iter_{i}/result.json").read_text())
        entry: dict[str, Any] = {"iteration": i, "marks": len(marks)}
        if not marks:
            per_iteration.append(entry)
            continue
        aug = _augment(c, codec, i, marks)
        entry["run"] = figures(RewardModel.load(wd / f"feedback/iter_{i}/rs.pt"), task, c, aug, marks, trajs, unmarked)
        entry["run"]["recorded_rs_marked_mean"] = recorded.get("rs_marked_mean")
        for arm in ARMS[1:]:
            if arm in ("context", "context Δy"):
                fn = context_augment if arm == "context" else context_dy_augment
                arm_marks, arm_aug = marks, [fn(x, codec, b0_windows, rngs[arm], c.noise_std) for x in aug]
            else:
                arm_marks = []
                for m in marks:
                    try:
                        augment_marks([(m[0], m[1], m[2], RuleExplanation(rule=RULES[arm]))], codec, 1, rngs[arm],
                                      c.noise_std, c.rule_scope)
                        arm_marks.append((m[0], m[1], m[2], RuleExplanation(rule=RULES[arm])))
                    except MarkRejected:
                        pass
                arm_aug = augment_marks(arm_marks, codec, c.p, rngs[arm], c.noise_std, c.rule_scope) if arm_marks else []
            entry[arm] = {"marks_used": len(arm_marks)}
            if not arm_aug:
                continue
            buf = bufs[arm]
            buf.add_iteration(arm_aug)
            if models[arm] is None:
                models[arm] = new_reward_model(codec.size, c.rs_fit, c.seed, codec.bounds() if c.rs_scale_inputs else None)
            t0 = time.perf_counter()
            models[arm].fit(buf, changed=buf.last_changed if c.rs_fit == "incremental" else None,
                            plan=RefitPlan(max_epochs=c.rs_max_epochs, rehearsal=c.rs_rehearsal))
            zero = np.flatnonzero(buf.counts[:len(b0_windows)] == 0)[:UNMARKED_ROWS]  # B⁽⁰⁾ rows still unmarked here
            entry[arm].update(figures(models[arm], task, c, arm_aug, marks, trajs, b0_windows[zero]),
                              fit_seconds=time.perf_counter() - t0, buffer=len(buf))
        rows.append([i, len(marks), *(entry[arm].get(k) for arm in ARMS for k in FIGURES)])
        per_iteration.append(entry)
        print(json.dumps(entry), flush=True)
    cols = ["iteration", "marks"] + [f"{arm}: {FIGURES[k]}" for arm in ARMS for k in FIGURES]
    payload = {
        "title": "Highway: R_s on the real marked windows, with the product's augmentation, real context or rule explanations",
        "budget": "full", "seconds": time.perf_counter() - t_start,
        "command": report.bench_command("bench/studies/highway_rs_marked_windows.py", argv),
        "config": {"run": wd.name, "upto": a.upto, "k": c.k, "p": c.p, "lmbda": c.lmbda, "rs_fit": c.rs_fit,
                   "b0_windows": len(b0_windows)},
        "tables": [{"title": "per iteration (the run's own marks; the other arms replayed from B⁽⁰⁾, R_s refit each iteration)",
                    "columns": cols, "rows": rows},
                   {"title": "how the agent changes lanes: the summary's 5-step windows by lane changes (every iteration)",
                    "columns": ["iteration", "marks", "0", "1", "2", "≥ 3 (marked)"], "rows": changes_rows}],
        "per_iteration": per_iteration,
        "notes": ["run: the run's own R_s after the iteration's refit (its rs_marked equals the run's recorded "
                  "rs_marked_mean). context: augmentation keeps y and the length and takes every other element "
                  "from a random real B⁽⁰⁾ window of the same length. context Δy: as context, but the copy's ego y is its "
                  "own first y plus the marked window's per-step changes (clipped to the road). rule arms: the marks explained by "
                  + "; ".join(f"{k}: {v}" for k, v in RULES.items()) + " (rule_scope " + c.rule_scope + "). The "
                  "marks are the run's own, so the agent is not retrained: this measures what R_s learns, not the "
                  "policy it would give.",
                  "λΣR_s per step: the shaping term along the iteration's summary trajectories, on the steps "
                  "inside a marked window and on the others."],
    }
    path = report.write_result("highway_rs_marked_windows", payload, a.out)
    print(path)


if __name__ == "__main__":
    main()
