"""``iters reproduce``: headless ITERS with the task's simulated user, baselines, metrics and a plot.

Example::

    iters reproduce --env gridworld --lmbda 0.1 --seeds 0 1 2 --out bench/results/repro-gridworld

writes ``metrics.csv`` / ``metrics.json`` (one row per method, λ, seed and iteration), ``summary.json``
(final figures per method) and ``convergence.png`` (ITERS vs M_env vs M_true, plus the published
reference curves from ``data/reference/original-eval/<env>/``, see data/reference/README.md). Results
written into ``bench/results/`` also regenerate the reproduction report (``iters reproduce-report``).
Runs resume: run directories (``--workdir``) and baselines (``--artifacts``) are reused.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[4]
# our metric name -> the published CSVs' column (after REFERENCE_COLUMNS renames Highway's)
METRIC_REFERENCE_COLUMNS = {"true_return": "True reward", "goal": "goal", "frequent_orders": "Frequent orders",
                            "lane_changes_per_window": "lane_changed"}


def reference_dir() -> Path:
    """The published per-iteration figures of the reference implementation (data/reference/README.md)."""
    return REPO_ROOT / "data" / "reference" / "original-eval"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("reproduce", help="run ITERS headless with the simulated user; metrics + plot",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="gridworld")
    p.add_argument("--lmbda", type=float, nargs="+", default=None, help="λ values (default: the task's best)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    for name in ("k", "n", "m", "l", "p", "eval-episodes", "summary-episodes", "b0-episodes"):
        p.add_argument(f"--{name}", type=int, default=None)
    p.add_argument("--budget-scale", type=float, default=1.0, help="multiply k (steps per iteration) by this")
    p.add_argument("--no-baselines", action="store_true")
    p.add_argument("--baselines-only", action="store_true", help="train (or collect) the baselines, no ITERS run")
    p.add_argument("--baseline-n", type=int, default=None, help="iterations of the baselines (default n)")
    p.add_argument("--no-relabel", action="store_true", help="keep stale shaped rewards in the replay buffer")
    p.add_argument("--rs-fit", choices=("incremental", "full"), default=None,
                   help="R_s refit: changed rows + rehearsal until validation stalls (default) or the reference's "
                        "20 epochs over all of B")
    p.add_argument("--rs-scale-inputs", action=argparse.BooleanOptionalAction, default=None,
                   help="R_s inputs scaled to [0, 1] by their bounds (default: on with the incremental refit)")
    p.add_argument("--b0-windows", choices=("all", "full"), default=None,
                   help="B⁽⁰⁾: windows of every length 1..l or of length l only (default: the task's)")
    p.add_argument("--rule-scope", choices=("marked", "window"), default=None,
                   help="rules hold on a window's marked steps or on all l slots incl. padding (the reference's); "
                        "default: the task's")
    p.add_argument("--user", default="default",
                   help="which of the task's simulated users marks (e.g. inventory: default | summary)")
    p.add_argument("--n-envs", type=int, default=None,
                   help="env processes per chunk (default: the task's; Highway: the CPUs available, at most 4)")
    _add_param_options(p)
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel (processes)")
    p.add_argument("--out", default=None, help="results directory (default bench/results/repro-<env>)")
    p.add_argument("--workdir", default=None, help="run directories (default <repo>/runs/reproduce)")
    p.add_argument("--artifacts", default=None, help="baseline cache (default <repo>/artifacts)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--collect", action="store_true",
                   help="train nothing: write results from what finished so far (run metrics, cached baselines)")
    p.set_defaults(func=main)


def _tag(env: str, lmbda: float, seed: int, k: int, n: int, relabel: bool, rs_fit: str = "incremental",
         rs_scaled: bool | None = None, extra: str = "") -> str:
    scaled = "" if rs_scaled is None else ("-rsscaled" if rs_scaled else "-rsraw")
    return (f"{env}-l{lmbda:g}-s{seed}-k{k}-n{n}{'' if relabel else '-norelabel'}"
            f"{'' if rs_fit in ('incremental', None) else '-rs' + rs_fit}{scaled}{extra}")


# RunParams fields with a flag of their own above (a flag, if named otherwise: --user, --seeds, --lmbda)
OWN_FLAGS = ("env", "k", "n", "m", "l", "p", "lmbda", "seed", "simulated_user", "eval_episodes",
             "summary_episodes", "b0_episodes", "relabel", "rs_fit", "rs_scale_inputs", "b0_windows",
             "rule_scope", "n_envs")


def _param_options() -> list[dict[str, Any]]:
    """Every other scalar run parameter, described by RunParams (a new knob gets its flag here)."""
    from iters.core.params import param_fields

    return [p for p in param_fields()
            if p["name"] not in OWN_FLAGS and p["kind"] in ("integer", "number", "boolean", "choice")]


def _add_param_options(p: argparse.ArgumentParser) -> None:
    kinds: dict[str, Any] = {"integer": int, "number": float}
    for opt in _param_options():
        flag, text = "--" + opt["name"].replace("_", "-"), opt["description"] + " (default: the task's)"
        if opt["kind"] == "boolean":
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=text)
        elif opt["kind"] == "choice":
            p.add_argument(flag, choices=opt["choices"], default=None, help=text)
        else:
            p.add_argument(flag, type=kinds[opt["kind"]], default=None, help=text)


def _given_params(args: argparse.Namespace) -> dict[str, Any]:
    """The values of those flags that were given."""
    return {o["name"]: getattr(args, o["name"]) for o in _param_options() if getattr(args, o["name"], None) is not None}


def _overrides_tag(args: argparse.Namespace) -> str:
    """The options given on the command line beyond those in the tag, so that a rerun with another
    --p or --summary-episodes gets its own run directory instead of resuming one made with other settings."""
    given = (("m", args.m), ("l", args.l), ("p", args.p), ("ev", args.eval_episodes),
             ("se", args.summary_episodes), ("b0", args.b0_episodes))
    tag = "".join(f"-{short}{v}" for short, v in given if v is not None)
    user = getattr(args, "user", "default")
    b0 = getattr(args, "b0_windows", None)
    return (tag + (f"-b0{b0}" if b0 else "")
            + (f"-rs{args.rule_scope}" if getattr(args, "rule_scope", None) else "")
            + ("" if user == "default" else f"-u{user}")
            + "".join(f"-{name}{value}" for name, value in _given_params(args).items()))


def _job(spec: dict[str, Any]) -> list[dict[str, Any]]:
    """One ITERS run or one baseline (in a worker process)."""
    from iters.core.envs.registry import get_task

    task = get_task(spec["env"])
    progress = not spec["quiet"]
    if spec.get("collect"):
        return _collect(task, spec)
    if spec["kind"] == "iters":
        from iters.core.loop import RunConfig, run_iters
        cfg = RunConfig(**spec["cfg"])
        rows = run_iters(cfg, progress=progress)
        return [{"method": "ITERS", "lmbda": cfg.lmbda, "seed": cfg.seed, **r} for r in rows]
    from iters.core.baselines import train_baseline
    c = spec["cfg"]
    curve = train_baseline(task, spec["kind"], c["env_kwargs"], c["seed"], c["k"], c["n"], spec["artifacts"],
                           c["dqn"], c["eval_episodes"])
    name = "M_env" if spec["kind"] == "env" else "M_true"
    return [{"method": name, "lmbda": None, "seed": c["seed"], "feedback": 0, **r} for r in curve]


def _collect(task: Any, spec: dict[str, Any]) -> list[dict[str, Any]]:
    """Rows of whatever already finished for this job (no training)."""
    c = spec["cfg"]
    if spec["kind"] == "iters":
        path = Path(c["workdir"]) / "metrics.json"
        rows = json.loads(path.read_text()) if path.exists() else []
        return [{"method": "ITERS", "lmbda": c["lmbda"], "seed": c["seed"], **r} for r in rows]
    from iters.core.baselines import baseline_dir
    env_kwargs = {**(task.env_kwargs or {}), **(task.defaults.get("env_kwargs") or {}), **c["env_kwargs"]}
    path = baseline_dir(spec["artifacts"], spec["kind"], task, env_kwargs, c["seed"], c["k"], c["n"], c["dqn"],
                        c["eval_episodes"]) / "curve.json"
    curve = json.loads(path.read_text())[: c["n"]] if path.exists() else []
    name = "M_env" if spec["kind"] == "env" else "M_true"
    return [{"method": name, "lmbda": None, "seed": c["seed"], "feedback": 0, **r} for r in curve]


def plan(args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    from iters.core.envs.registry import get_task

    task = get_task(args.env)
    d = task.defaults
    k = int(round((args.k or d["k"]) * args.budget_scale))
    n = args.n if args.n is not None else d["n"]
    if n < 1 or k < 1:
        raise SystemExit(f"iters reproduce: --n and --k must be at least 1 (got n={n}, k={k}); "
                         "--baselines-only trains just the baselines")
    lambdas = args.lmbda or [d["lmbda"]]
    workdir = Path(args.workdir or REPO_ROOT / "runs" / "reproduce")
    artifacts = str(args.artifacts or REPO_ROOT / "artifacts")
    from iters.core.params import ParamError, RunParams
    try:  # the same parameters a run created through the API has (an unknown --user fails here)
        options = dict(
            k=k, n=n, m=args.m, l=args.l, p=args.p, lmbda=lambdas[0], eval_episodes=args.eval_episodes,
            summary_episodes=args.summary_episodes, b0_episodes=args.b0_episodes, relabel=not args.no_relabel,
            rs_fit=getattr(args, "rs_fit", None), rs_scale_inputs=getattr(args, "rs_scale_inputs", None),
            b0_windows=getattr(args, "b0_windows", None), simulated_user=getattr(args, "user", "default"),
            rule_scope=getattr(args, "rule_scope", None), n_envs=getattr(args, "n_envs", None))
        options.update(_given_params(args))
        given = RunParams(env=args.env, **{key: v for key, v in options.items() if v is not None})
        params = given.resolved(task)
    except ParamError as e:
        flag = {"simulated_user": "user"}.get(e.field, e.field).replace("_", "-")
        raise SystemExit(f"iters reproduce: --{flag}: {e}") from None
    except ValueError as e:
        raise SystemExit(f"iters reproduce: {e}") from None
    n_envs = params.n_envs
    # what was given (the rest resolves in the loop, as for a run of the API), with the n_envs chosen here
    base = {**given.model_dump(), "eval_episodes": params.eval_episodes, "n_envs": n_envs, "artifacts": artifacts}
    jobs: list[dict[str, Any]] = []
    baselines: list[dict[str, Any]] = []
    if not args.no_baselines:
        for seed in args.seeds:
            for kind in ("env", "true") if task.has_true_reward else ("env",):
                baselines.append({"kind": kind, "env": args.env, "quiet": args.quiet, "artifacts": artifacts,
                             "cfg": {"env_kwargs": {}, "seed": seed, "k": k, "n": args.baseline_n or n, "dqn": {},
                                     "eval_episodes": base["eval_episodes"]}})
    for lmbda in ([] if getattr(args, "baselines_only", False) else lambdas):
        for seed in args.seeds:
            cfg = {**base, "lmbda": lmbda, "seed": seed,
                   "workdir": str(workdir / _tag(args.env, lmbda, seed, k, n, params.relabel, params.rs_fit,
                                                  getattr(args, "rs_scale_inputs", None),  # as given
                                                  # n_envs changes the transitions: its own directory
                                                  _overrides_tag(args) + (f"-e{n_envs}" if n_envs != 1 else "")))}
            jobs.append({"kind": "iters", "env": args.env, "quiet": args.quiet, "cfg": cfg})
    for j in jobs + baselines:
        j["collect"] = bool(getattr(args, "collect", False))
    meta = {"k": k, "n": n, "lambdas": lambdas, "n_envs": n_envs}
    return jobs + baselines, meta  # ITERS first: the result that matters


def write_results(rows: list[dict[str, Any]], out: Path, env: str, meta: dict[str, Any]) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(out / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    (out / "metrics.json").write_text(json.dumps(rows, indent=1, default=float))
    summary = summarize_rows(rows)
    summary["meta"] = meta
    summary["reference"] = reference_summary(env)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    plot(rows, out / "convergence.png", env, meta)
    return summary


def summarize_rows(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Final-iteration means over seeds per method/λ, plus marks per seed."""
    groups: dict[str, dict[int, list[dict[str, Any]]]] = {}
    for r in rows:
        key = r["method"] if r["method"] != "ITERS" else f"ITERS λ={r['lmbda']:g}"
        groups.setdefault(key, {}).setdefault(r["seed"], []).append(r)
    res: dict[str, Any] = {}
    for key, seeds in groups.items():
        finals = [max(v, key=lambda r: r["iteration"]) for v in seeds.values()]
        entry = {"seeds": sorted(seeds), "iterations": [f["iteration"] for f in finals]}
        for metric in ("true_return", "env_return", "goal", "frequent_orders", "lane_changes_per_window", "collision"):
            vals = [f[metric] for f in finals if f.get(metric) is not None]
            if vals:
                entry[metric] = float(np.mean(vals))
                entry[f"{metric}_std"] = float(np.std(vals))
        if key.startswith("ITERS"):
            entry["marks"] = [int(f.get("total_marks", 0)) for f in finals]
            entry["marks_mean"] = float(np.mean(entry["marks"]))
        res[key] = entry
    return res


REFERENCE_COLUMNS = {"iter": "Iteration", "true_reward": "True reward"}


def reference_frames(env: str) -> dict[str, Any]:
    import pandas as pd

    root = reference_dir() / env
    out: dict[str, Any] = {}
    # the published files: Highway's M_true curve is a CSV named ``expert`` (no suffix)
    for name, rels in (("IRS", ("best_summary_expl/IRS.csv",)), ("M_env", ("model_env.csv",)),
                       ("M_true", ("expert.csv", "expert"))):
        path = next((root / rel for rel in rels if (root / rel).is_file()), None)
        if path is not None:
            # the published CSVs name the same columns differently per env (GridWorld/Inventory vs Highway)
            out[name] = pd.read_csv(path).rename(columns=REFERENCE_COLUMNS)
    return out


def reference_summary(env: str) -> dict[str, Any]:
    res: dict[str, Any] = {}
    for name, df in reference_frames(env).items():
        last = df[df["Iteration"] == df["Iteration"].max()]
        if name == "IRS" and "lmbda" in df:
            res[name] = {f"λ={lm:g}": {"true_return": float(g["True reward"].mean()),
                                       "marks_per_seed": float(df[df.lmbda == lm].groupby("seed")["feedback"].sum().mean())}
                         for lm, g in last.groupby("lmbda")}
        else:
            res[name] = {"true_return": float(last["True reward"].mean())}
        if "lane_changed" in df:  # Highway: the paper plots lane changes per 5-step window
            res[name]["lane_changes_per_window"] = float(last["lane_changed"].mean())
    return res


def plot(rows: list[dict[str, Any]], path: Path, env: str, meta: dict[str, Any]) -> None:
    """Convergence plot: true reward per iteration and, beside it, the task's own metric (lane changes, goal
    rate, frequent orders), ours with ±1 std over seeds next to the published curves."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from iters.core.envs.registry import get_task

    df = pd.DataFrame(rows)
    metric = get_task(env).primary_metric
    metrics = ["true_return"] + ([metric] if metric in df and metric != "true_return" else [])
    fig, axes = plt.subplots(1, len(metrics), figsize=(8 * len(metrics), 5), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        _plot_metric(ax, df, m, env, meta)
    axes[0][0].set_title(f"{env}: k={meta['k']}, n={meta['n']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_metric(ax: Any, df: Any, metric: str, env: str, meta: dict[str, Any]) -> None:
    colors = {"M_env": "tab:red", "M_true": "tab:green"}
    for (method, lmbda), g in df.groupby(["method", df["lmbda"].fillna(-1)], sort=False):
        stats = g.groupby("iteration")[metric].agg(["mean", "std"]).fillna(0.0)
        seeds = g.seed.nunique()
        label = (f"ITERS λ={lmbda:g} (ours, {seeds} seed{'s' if seeds != 1 else ''})" if method == "ITERS"
                 else f"{method} (ours)")
        line, = ax.plot(stats.index, stats["mean"], label=label, color=colors.get(method))
        ax.fill_between(stats.index, stats["mean"] - stats["std"], stats["mean"] + stats["std"], alpha=0.15,
                        color=line.get_color())
    col = METRIC_REFERENCE_COLUMNS.get(metric)
    for name, ref in reference_frames(env).items():
        ref = ref[ref["Iteration"] <= meta["n"]]
        if col not in ref:
            continue
        if name == "IRS":
            for lm in meta.get("lambdas", []):
                sub = ref[np.isclose(ref["lmbda"], lm)]
                if len(sub):
                    m = sub.groupby("Iteration")[col].mean()
                    ax.plot(m.index, m.values, "--", color="black", label=f"published ITERS λ={lm:g}")
        else:
            m = ref.groupby("Iteration")[col].mean()
            ax.plot(m.index, m.values, ":", color=colors[name], label=f"published {name}")
    ax.set_xlabel("iteration")
    ax.set_ylabel("mean true reward per episode" if metric == "true_return" else metric.replace("_", " "))
    ax.legend(fontsize=8)


#: called with each results directory ``main`` has written (``reproduce_report`` adds itself here, so this
#: module does not import it)
RESULTS_WRITTEN: list[Callable[[Path], Any]] = []


def main(args: argparse.Namespace) -> int:
    jobs, meta = plan(args)
    out = Path(args.out or REPO_ROOT / "bench" / "results" / f"repro-{args.env}")
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    if args.jobs > 1:
        import multiprocessing as mp
        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as ex:
            for res in ex.map(_job, jobs):
                rows += res
    else:
        for j in jobs:
            rows += _job(j)
    if not rows:  # --collect over run directories that hold no finished iteration yet
        print(f"iters reproduce: no finished iteration to report in {args.workdir or 'the run directories'}; "
              "run without --collect first", file=sys.stderr)
        return 2
    meta.update({"env": args.env, "seconds": time.perf_counter() - t0, "seeds": args.seeds,
                 "budget_scale": args.budget_scale, "relabel": not args.no_relabel,
                 "rs_fit": args.rs_fit or "incremental", "rs_scale_inputs": args.rs_scale_inputs, "b0_windows": args.b0_windows,
                 "rule_scope": args.rule_scope, "user": args.user, "partial": bool(args.collect), "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
                 "command": "iters reproduce " + " ".join(_argv(args))})
    summary = write_results(rows, out, args.env, meta)
    print(json.dumps({k: v for k, v in summary.items() if k != "meta"}, indent=1, default=float))
    print(f"wrote {out}/metrics.csv, metrics.json, summary.json, convergence.png")
    for hook in RESULTS_WRITTEN:  # e.g. the reproduction report, which follows bench/results
        hook(out)
    return 0


def _argv(args: argparse.Namespace) -> list[str]:
    parts = []
    for key, val in sorted(vars(args).items()):
        if key in ("func", "command") or val in (None, False):
            continue
        flag = "--" + key.replace("_", "-")
        if val is True:
            parts.append(flag)
        elif isinstance(val, list):
            parts += [flag, *map(str, val)]
        else:
            parts += [flag, str(val)]
    return parts
