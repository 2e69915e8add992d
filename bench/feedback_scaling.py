"""How feedback processing grows with p and with |B|, and the vectorised speedup.

One iteration's feedback processing = augment one mark into p windows (A(T)) + Algorithm 1 on the
buffer (FeedbackBuffer.add_iteration) + retraining R_s on the whole buffer (RewardModel.fit).
Measured on the GridWorld layout (l=5, window size 36) with the GridWorld user's mark (4 turns, action
explanation); B is filled with random windows (M=0) like B⁽⁰⁾.

- p sweep: p = 1,000 → 100,000 at |B| = 10,000;  |B| sweep: 10⁴ → 10⁶ at p = 10,000.
- growth exponent = least-squares slope of log(time) on log(size), per component;
- memory peak = the kernel's peak RSS (VmHWM, reset before each point) minus the RSS before it;
- R_s retraining: budget ``reduced`` fits 1 epoch per point (the cost is linear in epochs; the
  20-epoch figure is that ×20, checked by one real 20-epoch fit), ``full`` fits the real 20 epochs;
- per-element reference (bench/reference_algorithm1.py) vs the vectorised buffer on the same marks,
  at much smaller sizes (it is O(p·|B|) Python calls), and its time extrapolated to p=10⁴, |B|=10⁵.

    python bench/feedback_scaling.py --budget reduced
"""
from __future__ import annotations

import gc
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report  # noqa: E402

NAME = "feedback_scaling"

BUDGETS: dict[str, dict[str, Any]] = {
    "smoke": {"p_sweep": [200, 400], "p_sweep_b": 1000, "b_sweep": [1000, 2000], "b_sweep_p": 200,
              "epochs": 1, "repeats": 1, "check_20": False,
              "ref_p": [5, 10], "ref_p_b": 50, "ref_b": [50, 100], "ref_b_p": 5, "kinds_p": 200},
    "reduced": {"p_sweep": [1000, 10000, 100000], "p_sweep_b": 10000,
                "b_sweep": [10000, 100000, 1000000], "b_sweep_p": 10000,
                "epochs": 1, "repeats": 2, "check_20": True,
                "ref_p": [25, 50, 100, 200], "ref_p_b": 1000, "ref_b": [250, 500, 1000, 2000], "ref_b_p": 50,
                "kinds_p": 10000},
    "full": {"p_sweep": [1000, 3000, 10000, 30000, 100000], "p_sweep_b": 10000,
             "b_sweep": [10000, 30000, 100000, 300000, 1000000], "b_sweep_p": 10000,
             "epochs": 20, "repeats": 3, "check_20": False,
             "ref_p": [25, 50, 100, 200, 400], "ref_p_b": 2000, "ref_b": [250, 500, 1000, 2000, 4000],
             "ref_b_p": 100, "kinds_p": 10000},
}


def _setup() -> tuple[Any, Any, np.ndarray, Any]:
    from iters.core.encoding import WindowCodec
    from iters.core.envs.registry import get_task
    from iters.core.explanations import ActionExplanation

    task = get_task("gridworld")
    codec = WindowCodec(task, 5)
    rng = np.random.default_rng(0)
    # a 4-turn segment: agent at (1,1), goal at (3,3), orientation cycling
    states = np.array([[1, 1, 3, 3, o % 4] for o in range(5)], dtype=np.float32)
    actions = np.ones(4, dtype=np.float32)
    key = codec.encode_segment(states, actions, rng)
    return task, codec, key, ActionExplanation()


def _filled_buffer(codec: Any, n: int, rng: np.random.Generator) -> Any:
    from iters.core.buffer import FeedbackBuffer

    buf = FeedbackBuffer(codec, capacity=max(1024, n))
    step = 200_000
    for i in range(0, n, step):
        k = min(step, n - i)
        buf.add_initial(codec.random_windows(k, rng.integers(1, codec.l + 1, k), rng))
    return buf


def _point(codec: Any, key: np.ndarray, expl: Any, n_b: int, p: int, epochs: int, repeats: int,
           seed: int) -> dict[str, Any]:
    """Augment p + add_iteration at |B|=n_b (``repeats`` times, fresh buffer each), then one R_s fit."""
    from iters.core.augment import augment
    from iters.core.buffer import AugmentedMark
    from iters.core.reward_model import RewardModel, configure_torch_threads

    configure_torch_threads(1)
    rng = np.random.default_rng(seed)
    t_aug, t_buf, mem_numpy = [], [], []
    buf = None
    for r in range(repeats):
        buf = None
        gc.collect()
        buf = _filled_buffer(codec, n_b, rng)
        base = report.rss_mb()
        report.peak_rss_reset()
        t0 = time.perf_counter()
        w = augment(key, expl, codec, p, rng)
        t1 = time.perf_counter()
        stats = buf.add_iteration([AugmentedMark(w, expl, key)])
        t2 = time.perf_counter()
        peak = report.peak_rss_mb()
        t_aug.append(t1 - t0)
        t_buf.append(t2 - t1)
        if peak is not None and base is not None:
            mem_numpy.append(peak - base)
        assert stats["new"] == p
    assert buf is not None
    model = RewardModel(codec.size, seed=seed, epochs=epochs)
    gc.collect()
    base = report.rss_mb()
    report.peak_rss_reset()
    t0 = time.perf_counter()
    fit = model.fit(buf)
    t_fit = time.perf_counter() - t0
    peak = report.peak_rss_mb()
    n_total = len(buf)
    buffer_mb = buf.windows.nbytes / 2 ** 20
    del buf, model
    gc.collect()
    return {"B": n_b, "p": p, "N_after": n_total, "augment_s": report.spread(t_aug), "buffer_s": report.spread(t_buf),
            "fit_s": t_fit, "fit_epochs": epochs, "fit_s_20_epochs": t_fit * 20 / epochs,
            "mem_augment_buffer_mb": max(mem_numpy) if mem_numpy else None,
            "mem_fit_mb": (peak - base) if (peak is not None and base is not None) else None,
            "buffer_windows_mb": buffer_mb, "fit_train_loss": fit.get("train_loss")}


def _total(pt: dict[str, Any]) -> float:
    return pt["augment_s"]["median"] + pt["buffer_s"]["median"] + pt["fit_s_20_epochs"]


def _reference(codec: Any, key: np.ndarray, expl: Any, n_b: int, p: int, seed: int) -> dict[str, Any]:
    """The per-element Algorithm 1 vs FeedbackBuffer.add_iteration on the same B and marks."""
    from iters.core.augment import augment
    from iters.core.buffer import AugmentedMark, FeedbackBuffer
    from reference_algorithm1 import reference_iteration

    rng = np.random.default_rng(seed)
    init = codec.random_windows(n_b, rng.integers(1, codec.l + 1, n_b), rng)
    init[: max(1, n_b // 20)] = augment(key, expl, codec, max(1, n_b // 20), rng)  # some earlier marks match
    m0 = np.zeros(n_b, dtype=np.float32)
    m0[: max(1, n_b // 20)] = 1.0
    marks = [AugmentedMark(augment(key, expl, codec, p, rng), expl, key)]
    t0 = time.perf_counter()
    b_ref, m_ref = reference_iteration(init.tolist(), m0.tolist(), marks, codec)
    t_ref = time.perf_counter() - t0
    times = []
    for _ in range(5):
        buf = FeedbackBuffer(codec)
        buf._append(init, m0)  # B with counts, as after an earlier iteration
        t0 = time.perf_counter()
        buf.add_iteration(marks)
        times.append(time.perf_counter() - t0)
    same = bool(np.allclose(np.asarray(m_ref, dtype=np.float32), buf.counts))
    t_vec = float(np.median(times))
    return {"B": n_b, "p": p, "reference_s": t_ref, "vectorised_s": t_vec, "speedup": t_ref / t_vec,
            "counts_equal": same}


def _kinds(p: int, seed: int) -> list[list[Any]]:
    """Augmentation time per explanation kind at p (one mark each, as the three simulated users make)."""
    from iters.core.augment import augment
    from iters.core.encoding import WindowCodec
    from iters.core.envs.registry import get_task
    from iters.core.explanations import FeatureExplanation, RuleExplanation

    rows = []
    rng = np.random.default_rng(seed)
    # Highway: 3 lane changes in 5 steps, feature explanation on y
    task = get_task("highway")
    codec = WindowCodec(task, 5)
    ys = np.array([0.0, 0.25, 0.0, 0.25, 0.0, 0.25], dtype=np.float32)
    st = np.zeros((6, codec.d), dtype=np.float32)
    st[:, 0], st[:, 1], st[:, 2], st[:, 3] = 1.0, 0.5, ys, 0.3
    key = codec.encode_segment(np.clip(st, codec.lows, codec.highs), np.array([0, 2, 0, 2, 0], np.float32), rng)
    t0 = time.perf_counter()
    augment(key, FeatureExplanation(("y",)), codec, p, rng)
    rows.append(["highway", "feature (y)", p, time.perf_counter() - t0])
    # Inventory: 6 orders in 7 days, rule explanation
    task = get_task("inventory")
    codec = WindowCodec(task, 7)
    st = np.full((8, codec.d), 10.0, dtype=np.float32)
    st = np.clip(st, codec.lows, codec.highs)
    key = codec.encode_segment(st, np.array([1, 1, 1, 0, 1, 1, 1], np.float32), rng)
    t0 = time.perf_counter()
    augment(key, RuleExplanation("COUNT(action > 0) > 5"), codec, p, rng)
    rows.append(["inventory", "rule COUNT(action > 0) > 5", p, time.perf_counter() - t0])
    return rows


def _plot(out: Path, p_pts: list[dict], b_pts: list[dict], ref_p: list[dict], ref_b: list[dict]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, pts, xkey, title, refs in ((axes[0], p_pts, "p", "p (|B| fixed)", ref_p),
                                       (axes[1], b_pts, "B", "|B| (p fixed)", ref_b)):
        xs = [pt[xkey] for pt in pts]
        ax.loglog(xs, [pt["augment_s"]["median"] for pt in pts], "o-", label="augment")
        ax.loglog(xs, [pt["buffer_s"]["median"] for pt in pts], "s-", label="buffer (Alg. 1, vectorised)")
        ax.loglog(xs, [pt["fit_s_20_epochs"] for pt in pts], "^-", label="R_s fit (20 epochs)")
        ax.loglog(xs, [_total(pt) for pt in pts], "k--", label="total")
        if refs:
            ax.loglog([r[xkey] for r in refs], [r["reference_s"] for r in refs], "x:", color="red",
                      label="buffer, per-element reference (smaller sizes)")
            ax.loglog([r[xkey] for r in refs], [r["vectorised_s"] for r in refs], "+:", color="green",
                      label="buffer, vectorised (same sizes)")
        ax.set_xlabel(title)
        ax.set_ylabel("seconds")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Feedback processing scaling (GridWorld layout, 1 mark)")
    fig.tight_layout()
    name = f"{NAME}.png"
    fig.savefig(out / name, dpi=90)
    plt.close(fig)
    return [name]


def run(budget: str = "reduced", out: str | Path = report.RESULTS_DIR) -> dict[str, Any]:
    cfg = BUDGETS[budget]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    machine = report.machine_info()
    task, codec, key, expl = _setup()
    p_pts = [_point(codec, key, expl, cfg["p_sweep_b"], p, cfg["epochs"], cfg["repeats"], 10 + i)
             for i, p in enumerate(cfg["p_sweep"])]
    b_pts = [_point(codec, key, expl, b, cfg["b_sweep_p"], cfg["epochs"], cfg["repeats"], 20 + i)
             for i, b in enumerate(cfg["b_sweep"])]
    check = None
    if cfg["check_20"]:  # one real 20-epoch fit to validate the ×20 extrapolation
        pt = _point(codec, key, expl, cfg["p_sweep_b"], 10000, 20, 1, 99)
        one = next((q for q in p_pts if q["p"] == 10000), None)
        check = {"fit_s_20_epochs_measured": pt["fit_s"],
                 "fit_s_20_epochs_extrapolated": one["fit_s_20_epochs"] if one else None}
    ref_p = [_reference(codec, key, expl, cfg["ref_p_b"], p, 30 + i) for i, p in enumerate(cfg["ref_p"])]
    ref_b = [_reference(codec, key, expl, b, cfg["ref_b_p"], 40 + i) for i, b in enumerate(cfg["ref_b"])]
    kinds = _kinds(cfg["kinds_p"], 50)

    def slopes(pts: list[dict], xkey: str) -> dict[str, float]:
        xs = [pt[xkey] for pt in pts]
        return {"augment": report.loglog_slope(xs, [pt["augment_s"]["median"] for pt in pts]),
                "buffer": report.loglog_slope(xs, [pt["buffer_s"]["median"] for pt in pts]),
                "fit": report.loglog_slope(xs, [pt["fit_s_20_epochs"] for pt in pts]),
                "total": report.loglog_slope(xs, [_total(pt) for pt in pts]),
                "mem_fit": report.loglog_slope(xs, [pt["mem_fit_mb"] or 0 for pt in pts])}

    s_p, s_b = slopes(p_pts, "p"), slopes(b_pts, "B")
    s_ref_p = report.loglog_slope([r["p"] for r in ref_p], [r["reference_s"] for r in ref_p])
    s_ref_b = report.loglog_slope([r["B"] for r in ref_b], [r["reference_s"] for r in ref_b])
    # the per-element reference is c·p·|B| python similarity calls: extrapolate to p=1e4, |B|=1e5
    c_ref = float(np.median([r["reference_s"] / (r["p"] * r["B"]) for r in ref_p + ref_b]))
    ref_at_paper = c_ref * 1e4 * 1e5
    vec_at_paper = next((pt["buffer_s"]["median"] for pt in b_pts if pt["B"] == 100000 and pt["p"] == 10000), None)
    plots = _plot(out, p_pts, b_pts, ref_p, ref_b) if budget != "smoke" else []
    fit_note = ("R_s fit timed for 1 epoch per point and multiplied by 20 (fit cost is linear in epochs)"
                if cfg["epochs"] == 1 else "R_s fit timed with the real 20 epochs")

    def rows(pts: list[dict]) -> list[list[Any]]:
        return [[pt["p"], pt["B"], pt["N_after"], pt["augment_s"], pt["buffer_s"], pt["fit_s_20_epochs"],
                 _total(pt), pt["mem_augment_buffer_mb"], pt["mem_fit_mb"], pt["buffer_windows_mb"]] for pt in pts]

    cols = ["p", "|B| before", "|B| after", "augment s", "buffer s", "R_s fit s (20 ep.)", "total s",
            "peak Δ MiB aug+buf", "peak Δ MiB fit", "B MiB"]
    big = b_pts[-1]
    res = {
        "title": "Feedback processing scaling (augment + Algorithm 1 + R_s retraining)",
        "budget": budget, "machine": machine, "config": cfg, "command": f"python bench/feedback_scaling.py --budget {budget}",
        "p_sweep": p_pts, "b_sweep": b_pts, "reference_p": ref_p, "reference_b": ref_b, "fit_check": check,
        "exponents": {"p": s_p, "B": s_b, "reference_p": s_ref_p, "reference_B": s_ref_b},
        "reference_extrapolated_s_at_p1e4_B1e5": ref_at_paper, "vectorised_s_at_p1e4_B1e5": vec_at_paper,
        "tables": [
            {"title": f"p sweep at |B| = {cfg['p_sweep_b']:,}", "columns": cols, "rows": rows(p_pts)},
            {"title": f"|B| sweep at p = {cfg['b_sweep_p']:,}", "columns": cols, "rows": rows(b_pts)},
            {"title": "Growth exponents (log-log slope of time on size)",
             "columns": ["sweep", "augment", "buffer", "R_s fit", "total", "fit memory"],
             "rows": [["p", s_p["augment"], s_p["buffer"], s_p["fit"], s_p["total"], s_p["mem_fit"]],
                      ["|B|", s_b["augment"], s_b["buffer"], s_b["fit"], s_b["total"], s_b["mem_fit"]]]},
            {"title": "Algorithm 1: per-element reference vs vectorised, same B and marks (smaller sizes)",
             "columns": ["p", "|B|", "reference s", "vectorised s (median of 5)", "speedup ×", "same M"],
             "rows": [[r["p"], r["B"], r["reference_s"], r["vectorised_s"], r["speedup"], r["counts_equal"]]
                      for r in ref_p + ref_b]},
            {"title": f"Augmentation per explanation kind (p = {cfg['kinds_p']:,})",
             "columns": ["env", "explanation", "p", "seconds"], "rows": kinds},
        ],
        "targets": [],
        "plots": plots,
        "notes": [
            fit_note + (f"; check at |B|=10⁴, p=10⁴: measured 20 epochs {check['fit_s_20_epochs_measured']:.1f} s vs "
                        f"extrapolated {check['fit_s_20_epochs_extrapolated']:.1f} s" if check else "") + ".",
            f"Exponents: total ~ p^{s_p['total']:.2f} and ~ |B|^{s_b['total']:.2f}; Algorithm 1 (vectorised) "
            f"~ |B|^{s_b['buffer']:.2f}, ~ p^{s_p['buffer']:.2f}; R_s fit ~ |B|^{s_b['fit']:.2f}.",
            f"At |B| = {big['B']:,}, p = {big['p']:,}: total {_total(big):.1f} s, of which R_s fit "
            f"{big['fit_s_20_epochs']:.1f} s ({100 * big['fit_s_20_epochs'] / _total(big):.0f} %); "
            f"fit memory peak +{big['mem_fit_mb'] if big['mem_fit_mb'] is not None else float('nan'):.0f} MiB over a {big['buffer_windows_mb']:.0f} MiB B.",
            f"Per-element reference: time ~ p^{s_ref_p:.2f}, ~ |B|^{s_ref_b:.2f} (O(p·|B|) Python calls, "
            f"{c_ref * 1e6:.1f} µs per (window, entry) pair); extrapolated to p = 10⁴, |B| = 10⁵: "
            f"{ref_at_paper / 3600:.1f} h vs {vec_at_paper if vec_at_paper is not None else float('nan'):.3f} s vectorised.",
            "Memory peaks: kernel VmHWM reset before each phase, minus the RSS before it (includes the copy when the "
            "buffer grows and torch's tensors of B during the fit).",
            "Torch with 1 intra-op thread (the worker's default on this machine).",
        ],
    }
    res["seconds"] = time.perf_counter() - t_start
    report.write_result(NAME, res, out)
    return res


def main(argv: Sequence[str] | None = None) -> None:
    a = report.bench_args(__doc__.split("\n")[0], argv)
    res = run(a.budget, a.out)
    for n in res["notes"]:
        print("-", n)


if __name__ == "__main__":
    main()
