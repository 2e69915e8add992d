"""Marks and iterations the simulated users need until the agent matches M_true.

Per environment: ``iters.core.loop.run_iters`` with the task's simulated user (the paper's), next to the
baselines M_true (DQN on R_true) and M_env (DQN on R_env), trained with the same k and n
(``iters.core.baselines.train_baseline``, cached). The ITERS agent *matches* M_true at iteration i when
its task metric (the task's ``primary_metric``: GridWorld goal rate, Inventory frequent-order days,
Highway lane changes per 5-step window) is within 10 % of M_true's final value, where 10 % is taken of
max(|M_true|, |M_env − M_true|) so that metrics whose M_true value is 0 (a count of bad behaviour) get
10 % of the gap M_env leaves. The same test on the true return (within 10 % of |M_true's true return|)
is reported beside it. Marks = the cumulative marks the simulated user gave up to that iteration.

Baselines and ITERS runs are cached under ``--cache`` (default $TMPDIR/iters-bench-cache), keyed by
their configuration: a run cut by a time limit resumes where it stopped on the next call.

Budgets: ``reduced`` = small k, n and p on GridWorld and Inventory (stops at the first match; not the
paper's figures, said in the result); ``full`` = the paper's k, n, p, all n iterations, the three
environments (hours: Highway alone is ~n·k/15 s of env steps).

    python bench/human_effort.py --budget reduced [--envs gridworld inventory] [--cache DIR]
"""
from __future__ import annotations

import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report  # noqa: E402

NAME = "human_effort"
PAPER_MARKS = {"gridworld": 3.0, "highway": 123.33, "inventory": 4.34}
TOL = 0.10

BUDGETS: dict[str, dict[str, Any]] = {
    "smoke": {"envs": ["gridworld"], "k": {"gridworld": 300}, "n": {"gridworld": 2}, "p": 100, "eval_episodes": 3,
              "summary_episodes": 4, "b0_episodes": {"gridworld": 5}, "stop_at_match": True},
    "reduced": {"envs": ["gridworld", "inventory"], "k": {"gridworld": 2000, "inventory": 1500},
                "n": {"gridworld": 4, "inventory": 4}, "p": 1000, "eval_episodes": 20, "summary_episodes": None,
                "b0_episodes": {"gridworld": 50, "inventory": 100}, "stop_at_match": True},
    "full": {"envs": ["gridworld", "inventory", "highway"], "k": {}, "n": {}, "p": None, "eval_episodes": None,
             "summary_episodes": None, "b0_episodes": {}, "stop_at_match": False},
}


class _Stop(Exception):
    pass


def _tol(m_true: float, m_env: float) -> float:
    return TOL * max(abs(m_true), abs(m_env - m_true))


def bench_env(env: str, b: dict[str, Any], cache: Path, seed: int = 0, progress: bool = False) -> dict[str, Any]:
    from iters.core import loop
    from iters.core.baselines import train_baseline
    from iters.core.envs.registry import get_task

    task = get_task(env)
    metric = task.primary_metric or "true_return"
    kw: dict[str, Any] = {"seed": seed, "artifacts": str(cache)}
    if env in b["k"]:
        kw["k"] = b["k"][env]
    if env in b["n"]:
        kw["n"] = b["n"][env]
    for key in ("p", "eval_episodes", "summary_episodes"):
        if b.get(key) is not None:
            kw[key] = b[key]
    if env in b["b0_episodes"]:
        kw["b0_episodes"] = b["b0_episodes"][env]
    # the run's workdir is keyed by its config, so a run stopped by a time limit resumes on the next call
    key = hashlib.sha256(json.dumps({"env": env, **kw}, sort_keys=True, default=str).encode()).hexdigest()[:12]
    wd = cache / f"run-{env}-{key}"
    cfg = loop.RunConfig(env=env, workdir=str(wd), **kw)
    c = cfg.resolved()
    t0 = time.perf_counter()
    base = {kind: train_baseline(task, kind, c.env_kwargs, seed, c.k, c.n, c.artifacts, c.dqn, c.eval_episodes)
            for kind in ("true", "env")}
    t_base = time.perf_counter() - t0
    m_true, m_env = base["true"][-1], base["env"][-1]
    tol = _tol(float(m_true[metric]), float(m_env[metric]))
    tol_ret = TOL * abs(float(m_true["true_return"]))
    rows: list[dict[str, Any]] = []
    match: dict[str, Any] = {}

    def on_iteration(row: dict[str, Any]) -> None:
        row = dict(row)
        row["metric_ok"] = bool(abs(float(row.get(metric, np.nan)) - float(m_true[metric])) <= tol)
        row["return_ok"] = bool(abs(float(row.get("true_return", np.nan)) - float(m_true["true_return"])) <= tol_ret)
        rows.append(row)
        if row["metric_ok"] and "metric" not in match:
            match["metric"] = row
        if row["return_ok"] and "return" not in match:
            match["return"] = row
        if b["stop_at_match"] and "metric" in match:
            raise _Stop

    t0 = time.perf_counter()
    try:
        loop.run_iters(cfg, progress=progress, on_iteration=on_iteration)
    except _Stop:
        pass
    t_iters = time.perf_counter() - t0
    # stable match: matched at the last iteration run and from some iteration on until then
    stable = None
    for r in reversed(rows):
        if not r["metric_ok"]:
            break
        stable = r
    first = match.get("metric")
    return {"env": env, "metric": metric, "config": {key: getattr(c, key) for key in (
        "k", "n", "m", "l", "p", "lmbda", "eval_episodes", "summary_episodes", "b0_episodes", "b0_policy")},
        "m_true": {key: m_true.get(key) for key in (metric, "true_return", "env_return")},
        "m_env": {key: m_env.get(key) for key in (metric, "true_return", "env_return")},
        "tolerance": tol, "tolerance_true_return": tol_ret,
        "informative": bool(abs(float(m_env[metric]) - float(m_true[metric])) > tol), "iterations_run": len(rows),
        "matched": first is not None, "match_iteration": first["iteration"] if first else None,
        "marks_to_match": first["total_marks"] if first else None,
        "stable_from_iteration": stable["iteration"] if stable else None,
        "return_match_iteration": match["return"]["iteration"] if "return" in match else None,
        "marks_to_return_match": match["return"]["total_marks"] if "return" in match else None,
        "total_marks": rows[-1]["total_marks"] if rows else 0, "paper_marks": PAPER_MARKS.get(env),
        "baselines_s": t_base, "iters_s": t_iters, "rows": [
            {key: r.get(key) for key in ("iteration", metric, "true_return", "env_return", "feedback", "total_marks",
                                         "metric_ok", "return_ok", "train_seconds", "feedback_seconds")}
            for r in rows],
        "curves": {"m_true": [x.get(metric) for x in base["true"]], "m_env": [x.get(metric) for x in base["env"]]}}


def from_reproduction(results: Path) -> dict[str, Any]:
    """The same match test on the rows of an ``iters reproduce`` results directory (metrics.json), per seed,
    against that seed's M_true / M_env at their last recorded iteration."""
    from iters.core.envs.registry import get_task

    summary = json.loads((results / "summary.json").read_text())
    meta = summary.get("meta", {})
    rows = json.loads((results / "metrics.json").read_text())
    env = meta.get("env") or results.name.split("-")[1]  # older results: repro-<env>-...
    task = get_task(env)
    metric = task.primary_metric or "true_return"
    seeds: dict[str, Any] = {}
    for seed in sorted({r["seed"] for r in rows if r["method"] == "ITERS"}):
        it = sorted((r for r in rows if r["method"] == "ITERS" and r["seed"] == seed), key=lambda r: r["iteration"])
        base = {m: sorted((r for r in rows if r["method"] == m and r["seed"] == seed), key=lambda r: r["iteration"])
                for m in ("M_true", "M_env")}
        if not it or not base["M_true"] or not base["M_env"]:
            continue
        m_true, m_env = base["M_true"][-1], base["M_env"][-1]
        tol = _tol(float(m_true[metric]), float(m_env[metric]))
        ok = [abs(float(r[metric]) - float(m_true[metric])) <= tol for r in it]
        first = next((r for r, o in zip(it, ok) if o), None)
        stable = None
        for r, o in zip(reversed(it), reversed(ok)):
            if not o:
                break
            stable = r
        seeds[str(seed)] = {"iterations_run": len(it), "m_true": m_true[metric], "m_env": m_env[metric],
                            "baseline_iterations": len(base["M_true"]), "tolerance": tol,
                            "match_iteration": first["iteration"] if first else None,
                            "marks_to_match": first["total_marks"] if first else None,
                            "stable_from_iteration": stable["iteration"] if stable else None,
                            "total_marks": it[-1]["total_marks"], "final": it[-1][metric],
                            "final_true_return": it[-1]["true_return"]}
    return {"env": env, "metric": metric, "results": str(results), "k": meta.get("k"), "seeds": seeds,
            "paper_marks": PAPER_MARKS.get(env)}


def write_from_reproductions(dirs: Sequence[str], out: str | Path, tag: str) -> dict[str, Any]:
    per = [from_reproduction(Path(d)) for d in dirs]
    rows = [[r["env"], r["metric"], r["k"], seed, v["iterations_run"], v["m_true"], v["m_env"], v["tolerance"],
             v["match_iteration"], v["marks_to_match"], v["stable_from_iteration"], v["total_marks"], v["final"],
             r["paper_marks"]] for r in per for seed, v in r["seeds"].items()]
    res = {"title": f"Human effort from the `iters reproduce` runs ({tag})", "budget": "full",
           "command": "python bench/human_effort.py --from-reproduction " + " ".join(dirs) + f" --tag {tag}",
           "envs": {r["env"]: r for r in per},
           "tables": [{"title": "per seed: first iteration within 10 % of M_true on the task metric",
                       "columns": ["env", "metric", "k", "seed", "iterations run", "M_true", "M_env", "± tol",
                                   "matched at it.", "marks then", "stable from it.", "marks in all", "final",
                                   "paper marks"], "rows": rows}],
           "notes": ["Computed from recorded runs (no training here); 'stable from' is the iteration from which the "
                     "metric stayed within the band until the last iteration run."]}
    report.write_result(f"{NAME}_{tag}", res, out)
    return res


def _plot(out: Path, per: dict[str, dict[str, Any]], name: str = NAME) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(per), figsize=(5.5 * len(per), 4), squeeze=False)
    for ax, (env, r) in zip(axes[0], per.items()):
        m = r["metric"]
        its = [x["iteration"] for x in r["rows"]]
        ax.plot(its, [x[m] for x in r["rows"]], "o-", label="ITERS")
        ax.plot(range(1, len(r["curves"]["m_true"]) + 1), r["curves"]["m_true"], "g--", label="M_true")
        ax.plot(range(1, len(r["curves"]["m_env"]) + 1), r["curves"]["m_env"], "r:", label="M_env")
        t = r["m_true"][m]
        ax.axhspan(t - r["tolerance"], t + r["tolerance"], color="g", alpha=0.1, label="±10 % band")
        ax2 = ax.twinx()
        ax2.step(its, [x["total_marks"] for x in r["rows"]], "k-", where="post", alpha=0.4)
        ax2.set_ylabel("cumulative marks", color="gray")
        ax.set_title(f"{env} (k={r['config']['k']}, p={r['config']['p']})")
        ax.set_xlabel("iteration")
        ax.set_ylabel(m)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=90)
    plt.close(fig)
    return [f"{name}.png"]


def run(budget: str = "reduced", out: str | Path = report.RESULTS_DIR, envs: Sequence[str] | None = None,
        cache: str | Path | None = None, progress: bool = False, tag: str | None = None,
        overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """``overrides``: k, n (ints, for every env), p, eval_episodes, stop_at_match; ``tag`` names the result
    ``human_effort_<tag>`` (a longer run kept beside the suite's)."""
    b = dict(BUDGETS[budget])
    for key, v in (overrides or {}).items():
        if v is None:
            continue
        if key in ("k", "n"):
            b[key] = {env: int(v) for env in (envs or b["envs"])}
        else:
            b[key] = v
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache_dir = Path(cache) if cache else Path(tempfile.gettempdir()) / "iters-bench-cache"
    cache_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    machine = report.machine_info()
    per: dict[str, Any] = {}
    res: dict[str, Any] = {}
    for env in (envs or b["envs"]):  # the result is rewritten after each env (a time limit keeps what is done)
        per[env] = bench_env(env, b, cache_dir, progress=progress)
        res = _result(per, b, budget, machine, t_start, out, tag, overrides, envs)
    return res


def _result(per: dict[str, Any], b: dict[str, Any], budget: str, machine: dict[str, Any], t_start: float,
            out: Path, tag: str | None, overrides: dict[str, Any] | None, envs: Sequence[str] | None) -> dict[str, Any]:
    rows, targets, notes = [], [], []
    for env, r in per.items():
        m = r["metric"]
        rows.append([env, m, r["config"]["k"], r["config"]["n"], r["config"]["p"], r["m_true"][m], r["m_env"][m],
                     r["tolerance"], r["iterations_run"], r["match_iteration"], r["marks_to_match"],
                     r["return_match_iteration"], r["marks_to_return_match"], r["paper_marks"],
                     (r["baselines_s"] + r["iters_s"]) / 60])
        targets.append({"item": f"{env}: marks until {m} within 10 % of M_true's", "target": f"paper: {r['paper_marks']} marks",
                        "measured": r["marks_to_match"] if r["matched"] else f"not matched in {r['iterations_run']} it. "
                                                                             f"({r['total_marks']} marks)",
                        "met": ((r["marks_to_match"] <= r["paper_marks"]) if r["matched"] else False)
                        if r["informative"] else None})
        if not r["informative"]:
            notes.append(f"{env}: M_env is already within the band of M_true on {m} at this budget "
                         f"({r['m_env'][m]} vs {r['m_true'][m]}), so a match says nothing here.")
    tables = [{"title": "Marks and iterations until the ITERS agent matches M_true",
               "columns": ["env", "metric", "k", "n", "p", "M_true", "M_env", "± tol", "iterations run",
                           "matched at it.", "marks then", "true-return match it.", "marks then", "paper marks",
                           "minutes (baselines + ITERS)"], "rows": rows}]
    for env, r in per.items():
        m = r["metric"]
        tables.append({"title": f"{env}: per iteration", "columns": ["iteration", m, "true return", "env return",
                                                                   "marks", "total marks", "match"],
                       "rows": [[x["iteration"], x[m], x["true_return"], x["env_return"], x["feedback"],
                                 x["total_marks"], x["metric_ok"]] for x in r["rows"]]})
    pending = [e for e in (envs or b["envs"]) if e not in per]
    if pending:
        notes.append(f"Not measured yet: {pending} (if this note is in the final result, the bench was stopped by "
                     "its time limit).")
    if budget != "full":
        notes.append(f"Budget {budget}: k, n, p (and Inventory's B⁽⁰⁾) far below the paper's, ITERS stops at the first "
                     "match and M_true/M_env are trained for the same small k·n — a check that the loop and users "
                     "work end to end, not the paper's figures. `--budget full` runs the paper's budgets (hours).")
    else:
        notes.append("Full budget: the paper's k, n, p; all n iterations; the match iteration is the first within "
                     "the band, 'stable from' in the JSON is the iteration from which it stayed there.")
    name = f"{NAME}_{tag}" if tag else NAME
    if overrides and any(v is not None for v in overrides.values()):
        notes.append(f"Overrides of the {budget} budget: {overrides}.")
    res = {"title": "Human effort: marks until the agent matches M_true" + (f" ({tag} run)" if tag else ""),
           "budget": budget,
           "machine": machine, "config": b, "command": report.bench_command("bench/human_effort.py") if __name__ == "__main__"
           else f"python bench/human_effort.py --budget {budget}",
           "envs": per, "tables": tables, "targets": targets, "notes": notes,
           "plots": _plot(out, per, name) if budget != "smoke" else [], "seconds": time.perf_counter() - t_start}
    report.write_result(name, res, out)
    return res


def main(argv: Sequence[str] | None = None) -> None:
    def extra(ap: Any) -> None:
        ap.add_argument("--envs", nargs="+", default=None)
        ap.add_argument("--cache", default=None, help="baseline/run cache (default $TMPDIR/iters-bench-cache)")
        ap.add_argument("--progress", action="store_true")
        ap.add_argument("--tag", default=None, help="write human_effort_<tag>.json (a longer run)")
        ap.add_argument("--k", type=int, default=None)
        ap.add_argument("--n", type=int, default=None)
        ap.add_argument("--p", type=int, default=None)
        ap.add_argument("--eval-episodes", type=int, default=None)
        ap.add_argument("--all-iterations", action="store_true", help="do not stop at the first match")
        ap.add_argument("--from-reproduction", nargs="+", default=None, metavar="DIR",
                        help="train nothing: the match figures of `iters reproduce` results directories")

    a = report.bench_args(__doc__.split("\n")[0], argv, extra)
    if a.from_reproduction:
        res = write_from_reproductions(a.from_reproduction, a.out, a.tag or "paper")
        print(json.dumps(res["tables"][0], indent=1, default=str))
        return
    res = run(a.budget, a.out, a.envs, a.cache, a.progress, a.tag,
              {"k": a.k, "n": a.n, "p": a.p, "eval_episodes": a.eval_episodes,
               "stop_at_match": False if a.all_iterations else None})
    print(json.dumps(res["tables"][0], indent=1, default=str))


if __name__ == "__main__":
    main()
