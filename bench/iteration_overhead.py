"""A whole ITERS iteration over plain ``DQN.learn(k)`` of the same k on the same env.

ITERS iteration i (i >= 2, so the chunk is shaped by the R_s of iteration i-1), as the worker does it:
  train   = ``loop.train_chunk`` (load DQN + replay buffer checkpoint, relabel, learn k shaped steps,
            save checkpoint), with a store progress write every second;
  unroll  = ``loop.summarize`` (top-m of 50 episodes);  evaluation = ``loop.evaluate`` (100 episodes);
  store   = temp SQLite (Alembic schema): iteration status, progress, summary rows, metrics, marks;
  feedback = ``loop.apply_feedback`` (augment p per mark + Algorithm 1 + R_s refit + save B, R_s).
Plain = SB3 DQN (standard replay buffer, same DQN kwargs) on the task env alone, ``learn(k,
reset_num_timesteps=False)`` continuing from its own earlier chunks, with the same per-chunk ε schedule.
Pairs are interleaved (ITERS, plain / plain, ITERS ...) and the ratio is taken per pair.

The marks are the task's simulated user's; if it marks nothing (the policy already behaves), one
action-explained mark of the first steps of the best trajectory is used instead, so that every timed
iteration does its feedback work (counted in ``forced_marks``).

Every budget builds B⁽⁰⁾ as the product does; ``reduced`` uses a smaller k and says so; the projected
ratio at the paper's k scales the per-step parts (train) by k and keeps the per-iteration parts fixed.

    python bench/iteration_overhead.py --budget reduced
"""
from __future__ import annotations

import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report  # noqa: E402

NAME = "iteration_overhead"
TARGET = 1.20

BUDGETS: dict[str, dict[str, Any]] = {
    "smoke": {"envs": ["gridworld"], "k": {"gridworld": 300}, "pairs": 1, "p": 200, "eval_episodes": 3,
              "summary_episodes": 4, "b0_episodes": {"gridworld": 5}, "profile": False},
    "reduced": {"envs": ["gridworld", "inventory"], "k": {"gridworld": 3000, "inventory": 3000}, "pairs": 2,
                "p": None, "eval_episodes": None, "summary_episodes": None,
                "b0_episodes": {}, "profile": True},  # B⁽⁰⁾ as the product builds it; profile: first env only
    "full": {"envs": ["gridworld", "inventory"], "k": {}, "pairs": 3, "p": None, "eval_episodes": None,
             "summary_episodes": None, "b0_episodes": {}, "profile": True},
}


class Store:
    """The store writes of one worker iteration, on a temp SQLite file."""

    def __init__(self, path: Path, cfg: Any, task: Any) -> None:
        from iters.store.db import make_engine, make_session_factory
        from iters.store.migrate import upgrade_db
        from iters.store.runs import create_run
        from iters.store.users import ensure_local_user

        url = f"sqlite:///{path}"
        upgrade_db(url)
        self.engine = make_engine(url)
        self.sf = make_session_factory(self.engine)
        self.task = task
        c = cfg.resolved()
        with self.sf() as s:
            user = ensure_local_user(s)
            run = create_run(s, user.id, env=c.env, env_kwargs=c.env_kwargs, k=c.k, n=c.n, m=c.m, l=c.l, p=c.p,
                             lmbda=c.lmbda, dqn=c.dqn, seed=c.seed)
            s.commit()
            self.run_id, self.user_id = run.id, user.id
        self.seconds = 0.0

    def _t(self, fn: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn()
        finally:
            self.seconds += time.perf_counter() - t0

    def status(self, i: int, status: str) -> None:
        from iters.store import iterations as its

        def f() -> None:
            with self.sf() as s:
                its.set_iteration_status(s, self.run_id, i, status)
        self._t(f)

    def progress(self, i: int, done: int, total: int) -> None:
        from iters.store import iterations as its

        def f() -> None:
            with self.sf() as s:
                its.set_progress(s, self.run_id, i, done / max(1, total), steps_done=done)
        self._t(f)

    def summary(self, i: int, trajs: Sequence[Any], metrics: dict[str, Any]) -> list[int]:
        from iters.store import iterations as its

        def f() -> list[int]:
            with self.sf() as s:
                rows = its.save_summary(s, self.run_id, i, trajs, self.task.feature_names, self.task.actions,
                                        metrics=[self.task.metrics(t) for t in trajs])
                its.record_metrics(s, self.run_id, i, metrics=metrics, commit=False)
                its.set_iteration_status(s, self.run_id, i, "awaiting_feedback")
                return [r.id for r in rows]
        return self._t(f)

    def marks(self, i: int, row_ids: list[int], marks: Sequence[Any]) -> None:
        from iters.core.explanations import explanation_to_dict
        from iters.store import iterations as its
        from iters.store.marks import add_mark

        def f() -> None:
            with self.sf() as s:
                it = its.get_iteration(s, self.run_id, i)
                for rank, start, end, expl in marks:
                    add_mark(s, it.id, row_ids[rank], int(start), int(end), explanation_to_dict(expl), self.user_id)
                its.set_iteration_status(s, self.run_id, i, "shaping", commit=False)
                s.commit()
        self._t(f)

    def feedback_done(self, i: int, stats: dict[str, Any]) -> None:
        from iters.store import iterations as its

        def f() -> None:
            with self.sf() as s:
                its.record_metrics(s, self.run_id, i, metrics={"feedback": stats}, commit=False)
                its.set_iteration_status(s, self.run_id, i, "done")
        self._t(f)

    def close(self) -> None:
        self.engine.dispose()


def _marks(task: Any, trajs: Sequence[Any], l: int) -> tuple[list[tuple[int, int, int, Any]], bool]:
    from iters.core.explanations import ActionExplanation

    specs = task.simulated_user(trajs, l) if task.simulated_user else []
    if specs:
        return [(m.trajectory, m.start_step, m.end_step, m.explanation) for m in specs], False
    t = trajs[0]
    n = int(min(l, len(t.actions)))
    return [(0, 0, n - 1, ActionExplanation())], True


def iters_iteration(cfg: Any, i: int, store: Store, task: Any) -> dict[str, float]:
    """One whole ITERS iteration with per-phase wall-clock."""
    from iters.core import loop

    store.seconds = 0.0
    last = [-1e9]
    t_all = time.perf_counter()
    store.status(i, "training")

    def progress(done: int, total: int) -> bool:
        now = time.monotonic()
        if now - last[0] >= 1.0 or done >= total:
            last[0] = now
            store.progress(i, done, total)
        return True

    t0 = time.perf_counter()
    meta = loop.train_chunk(cfg, i, progress)
    t_train = time.perf_counter() - t0
    t0 = time.perf_counter()
    trajs = loop.summarize(cfg, i)
    t_unroll = time.perf_counter() - t0
    t0 = time.perf_counter()
    ev = loop.evaluate(cfg, i)
    t_eval = time.perf_counter() - t0
    row_ids = store.summary(i, trajs, ev)
    marks, forced = _marks(task, trajs, cfg.resolved().l)
    store.marks(i, row_ids, marks)
    t0 = time.perf_counter()
    fb = loop.apply_feedback(cfg, i, [(trajs[r], s, e, x) for r, s, e, x in marks])
    t_fb = time.perf_counter() - t0
    store.feedback_done(i, fb)
    total = time.perf_counter() - t_all
    return {"total_s": total, "train_s": t_train - 0.0, "learn_and_load_s": float(meta.get("train_seconds", 0.0)),
            "checkpoint_save_s": t_train - float(meta.get("train_seconds", 0.0)), "unroll_s": t_unroll,
            "evaluate_s": t_eval, "feedback_s": t_fb, "augment_s": fb.get("augment_seconds"),
            "buffer_s": fb.get("buffer_seconds"), "rs_fit_s": fb.get("fit_seconds"), "store_s": store.seconds,
            "buffer_size": fb.get("buffer_size"), "marks": len(marks), "forced_marks": int(forced),
            "relabelled": meta.get("relabelled")}


def _plain_model(task: Any, cfg: Any) -> Any:
    from stable_baselines3.common.monitor import Monitor

    from iters.core.training import build_model

    c = cfg.resolved()
    env = Monitor(task.make_env(**{**(task.env_kwargs or {}), **c.env_kwargs}))
    # the ITERS stack's model (same optimizer path) minus the relabelling buffer, so the ratio measures ITERS alone
    return build_model(task, env, c.seed, c.dqn, relabelling=False)


def plain_chunk(model: Any, k: int, i: int) -> float:
    from iters.core import training

    t0 = time.perf_counter()
    training.train_chunk(model, k, i)  # = model.learn(k, reset_num_timesteps=False) with the chunk's ε schedule
    return time.perf_counter() - t0


def bench_env(env: str, bcfg: dict[str, Any], seed: int = 0, profile_it: bool = True) -> dict[str, Any]:
    from iters.core import loop
    from iters.core.envs.registry import get_task

    task = get_task(env)
    k_paper = int(task.defaults["k"])
    k = int(bcfg["k"].get(env, k_paper))
    pairs = int(bcfg["pairs"])
    tmp = Path(tempfile.mkdtemp(prefix=f"iters-bench-{env}-"))
    try:
        kw: dict[str, Any] = {"k": k, "n": pairs + 1, "seed": seed}
        for key in ("p", "eval_episodes", "summary_episodes", "rs_fit"):
            if bcfg.get(key) is not None:
                kw[key] = bcfg[key]
        if env in bcfg["b0_episodes"]:
            kw["b0_episodes"] = bcfg["b0_episodes"][env]
        cfg = loop.RunConfig(env=env, workdir=str(tmp / "run"), **kw)
        c = cfg.resolved()
        store = Store(tmp / "store.sqlite", cfg, task)
        t0 = time.perf_counter()
        loop.init_run(cfg)
        t_init = time.perf_counter() - t0
        # iteration 1 (unshaped chunk, first R_s fit) - not a timed pair; profiled when asked
        profile = None
        if bcfg["profile"] and profile_it:
            first, profile = report.profile_top(lambda: iters_iteration(cfg, 1, store, task), 18)
        else:
            first = iters_iteration(cfg, 1, store, task)
        plain = _plain_model(task, cfg)
        plain_chunk(plain, k, 1)
        rows = []
        for j in range(pairs):
            i = j + 2
            if j % 2 == 0:
                it = iters_iteration(cfg, i, store, task)
                pl = plain_chunk(plain, k, i)
            else:
                pl = plain_chunk(plain, k, i)
                it = iters_iteration(cfg, i, store, task)
            rows.append({"iteration": i, "plain_s": pl, **it, "ratio": it["total_s"] / pl})
        store.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    ratio = report.spread([r["ratio"] for r in rows])
    med = lambda key: float(np.median([r[key] or 0.0 for r in rows]))  # noqa: E731
    plain_med = med("plain_s")
    # projection to the paper's k: per-step parts (plain learn; ITERS train) scale with k, the rest stays
    fixed = med("total_s") - med("train_s")
    scale = k_paper / k
    projected = (med("train_s") * scale + fixed) / (plain_med * scale)
    # most iterations of a real run get no marks (GridWorld paper budget: 37 of 39), so no R_s refit
    projected_no_fb = (med("train_s") * scale + fixed - med("feedback_s")) / (plain_med * scale)
    phases = ["train_s", "checkpoint_save_s", "unroll_s", "evaluate_s", "store_s", "feedback_s", "augment_s",
              "buffer_s", "rs_fit_s"]
    return {"env": env, "k": k, "k_paper": k_paper, "pairs": pairs, "config": {
        key: getattr(c, key) for key in ("k", "n", "m", "l", "p", "lmbda", "eval_episodes", "summary_episodes",
                                         "b0_episodes", "b0_policy", "rs_fit")},
            "init_run_s": t_init, "first_iteration": first, "rows": rows, "ratio": ratio,
            "ratio_projected_paper_k": projected, "ratio_projected_paper_k_no_feedback": projected_no_fb,
            "phase_medians_s": {p: med(p) for p in phases},
            "plain_median_s": plain_med, "profile_iteration_1": profile}


def run(budget: str = "reduced", out: str | Path = report.RESULTS_DIR, rs_fit: str | None = None) -> dict[str, Any]:
    """Benches each env in turn and rewrites the result after each (a time limit keeps what is done)."""
    bcfg = {**BUDGETS[budget], **({"rs_fit": rs_fit} if rs_fit else {})}
    t_start = time.perf_counter()
    machine = report.machine_info()
    per: dict[str, Any] = {}
    res: dict[str, Any] = {}
    for j, env in enumerate(bcfg["envs"]):
        per[env] = bench_env(env, bcfg, profile_it=(j == 0 or budget == "full"))
        res = _result(per, bcfg, budget, machine, t_start, out)
    return res


def _result(per: dict[str, Any], bcfg: dict[str, Any], budget: str, machine: dict[str, Any], t_start: float,
            out: str | Path) -> dict[str, Any]:
    tables, targets, notes, profile = [], [], [], {}
    phase_rows = []
    for env, r in per.items():
        at_paper = r["k"] == r["k_paper"]
        targets.append({"item": f"{env}: ITERS iteration / DQN.learn(k), k = {r['k']:,}"
                        + ("" if at_paper else f" (reduced; paper k = {r['k_paper']:,})"),
                        "target": f"≤ {TARGET} at the paper's k", "measured": r["ratio"],
                        "met": bool(r["ratio"]["median"] <= TARGET) if at_paper else None})
        noisy = r["phase_medians_s"]["train_s"] < r["plain_median_s"]  # shaped train faster than plain: noise
        if not at_paper:
            targets.append({"item": f"{env}: projected to the paper's k = {r['k_paper']:,}"
                            + (" (noisy: shaped train < plain)" if noisy else ""),
                            "target": f"≤ {TARGET}", "measured": r["ratio_projected_paper_k"],
                            "met": None if noisy else bool(r["ratio_projected_paper_k"] <= TARGET)})
            targets.append({"item": f"{env}: projected to the paper's k, an iteration without marks (no R_s refit)"
                            + (" (noisy: shaped train < plain)" if noisy else ""),
                            "target": f"≤ {TARGET}", "measured": r["ratio_projected_paper_k_no_feedback"],
                            "met": None if noisy else bool(r["ratio_projected_paper_k_no_feedback"] <= TARGET)})
        ph = r["phase_medians_s"]
        phase_rows.append([env, r["k"], r["plain_median_s"], sum(ph[p] for p in ("train_s", "unroll_s", "evaluate_s",
                                                                                  "store_s", "feedback_s")),
                           ph["train_s"], ph["checkpoint_save_s"], ph["unroll_s"], ph["evaluate_s"], ph["store_s"],
                           ph["feedback_s"], ph["augment_s"], ph["buffer_s"], ph["rs_fit_s"],
                           float(np.median([x["buffer_size"] for x in r["rows"]]))])
        tables.append({"title": f"{env}: interleaved pairs (k = {r['k']:,}; config {r['config']})",
                       "columns": ["iteration", "plain DQN.learn s", "ITERS iteration s", "ratio", "train s",
                                   "unroll s", "evaluate s", "store s", "feedback s", "R_s fit s", "marks (forced)"],
                       "rows": [[x["iteration"], x["plain_s"], x["total_s"], x["ratio"], x["train_s"], x["unroll_s"],
                                 x["evaluate_s"], x["store_s"], x["feedback_s"], x["rs_fit_s"],
                                 f"{x['marks']} ({x['forced_marks']})"] for x in r["rows"]]})
        if r["profile_iteration_1"]:
            profile[f"{env} iteration 1 (unshaped chunk + first R_s fit)"] = r["profile_iteration_1"]["by_cumtime"]
            profile[f"{env} iteration 1, by own time"] = r["profile_iteration_1"]["by_tottime"]
        fixed = r["phase_medians_s"]
        share = {p: fixed[p] / max(1e-9, sum(fixed[q] for q in ("train_s", "unroll_s", "evaluate_s", "store_s",
                                                                   "feedback_s")))
                 for p in ("train_s", "unroll_s", "evaluate_s", "store_s", "feedback_s", "rs_fit_s")}
        notes.append(f"{env}: ratio {r['ratio']['median']:.2f} at k = {r['k']:,}; ITERS time shares: "
                     + ", ".join(f"{p[:-2]} {100 * v:.0f} %" for p, v in share.items())
                     + f"; train alone / plain = {fixed['train_s'] / r['plain_median_s']:.2f} "
                       "(shaping + checkpoint load/save + relabel).")
        if fixed["train_s"] < r["plain_median_s"]:
            notes.append(f"{env}: the shaped train phase measured faster than the plain chunk, which it cannot be "
                         "in expectation (shaping_overhead measures it slower): the machine's load changed more between the "
                         "two halves of a pair than the effect; treat this env's ratio as noisy.")
    tables.insert(0, {"title": "Phase medians (seconds) of the timed ITERS iterations",
                      "columns": ["env", "k", "plain", "ITERS", "train (incl. ckpt)", "ckpt save", "unroll", "evaluate",
                                  "store", "feedback", "augment", "Alg. 1", "R_s fit", "|B| after"],
                      "rows": phase_rows})
    notes += [
        "Projection to the paper's k: the train phase and plain learn scale with k; unroll, evaluation, store and "
        "feedback processing are per-iteration costs that do not (R_s fit grows with |B|, i.e. with iterations × p).",
        "The cProfile block profiles iteration 1 (not a timed pair; its chunk is unshaped) to show where the "
        "per-iteration time goes; shaping_overhead covers the shaped chunk itself.",
    ]
    pending = [e for e in bcfg["envs"] if e not in per]
    if pending:
        notes.append(f"Not measured yet: {pending} (if this note is in the final result, the bench was stopped by "
                     "its time limit after the envs above).")
    if budget != "full":
        b0 = f", b0_episodes {bcfg['b0_episodes']}" if bcfg["b0_episodes"] else ""
        notes.append(f"Budget {budget}: k smaller than the paper's ({bcfg['k']}{b0}); the ratio at small k "
                     "overstates the overhead, see the projection.")
    res = {"title": "ITERS overhead per iteration (whole iteration / plain DQN.learn(k))", "budget": budget,
           "machine": machine, "config": bcfg, "command": f"python bench/iteration_overhead.py --budget {budget}"
           + (f" --rs-fit {bcfg['rs_fit']}" if bcfg.get("rs_fit") else ""),
           "envs": {e: {k: v for k, v in r.items() if k != "profile_iteration_1"} for e, r in per.items()},
           "tables": tables, "targets": targets, "notes": notes, "profile": profile,
           "seconds": time.perf_counter() - t_start}
    report.write_result(NAME, res, out)
    return res


def main(argv: Sequence[str] | None = None) -> None:
    def extra(ap: Any) -> None:
        ap.add_argument("--rs-fit", choices=("full", "incremental"), default=None,
                        help="R_s refit mode of the ITERS iterations (default: RunConfig's)")
    a = report.bench_args(__doc__.split("\n")[0], argv, extra=extra)
    res = run(a.budget, a.out, rs_fit=a.rs_fit)
    for t in res["targets"]:
        print(t["item"], report._cell(t["measured"]), t["met"])
    for n in res["notes"]:
        print("-", n)


if __name__ == "__main__":
    main()
