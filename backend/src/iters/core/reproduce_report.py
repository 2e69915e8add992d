"""``iters reproduce-report``: the reproduction report, regenerated from the committed results.

Reads every ``bench/results/repro-*/`` directory (``summary.json`` and ``metrics.json``, written by
``iters reproduce``) and the published per-iteration figures in ``data/reference/original-eval/``, and writes

- ``docs/reproduction.md``: one table per environment (published, ours, seeds, budget, marks, command), one
  row per results directory, and the convergence plots of the headline runs;
- ``docs/reproduction/<dir>.png``: those plots, drawn again from ``metrics.json`` (``reproduce.plot``);
- the reproduction table of ``README.md`` between its ``reproduction`` markers: one line per environment,
  from the headline runs in :data:`HEADLINE`.

Nothing is trained; the command only reads results files. ``--check`` writes nothing and exits 1 when a
page differs from what the results give (what tests/docs runs).
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from iters.core import reproduce
from iters.core.reproduce import METRIC_REFERENCE_COLUMNS, REPO_ROOT

RESULTS = REPO_ROOT / "bench" / "results"
DOCS = REPO_ROOT / "docs"
README = REPO_ROOT / "README.md"
START, END = "<!-- reproduction:start -->", "<!-- reproduction:end -->"
ENVS = ("gridworld", "inventory", "highway")
LAMBDA = {"gridworld": 0.1, "inventory": 0.5, "highway": 2.0}  # the paper's λ per environment
# The run per environment that the README's table shows: the product's defaults where they reproduce.
HEADLINE = {"gridworld": "repro-gridworld-paper-defaults",
            "inventory": "repro-inventory-paper-rsincremental",
            "highway": "repro-highway-paper"}
METRIC_LABEL = {"goal": "goal rate", "frequent_orders": "frequent-order days",
                "lane_changes_per_window": "lane changes per window"}
# Flags of a recorded command that only say how it was recorded (results written from finished runs,
# less output, where run directories lived) or repeat a default: left out of the command shown.
BOOKKEEPING = {"--collect": 0, "--quiet": 0, "--workdir": 1, "--artifacts": 1}
DEFAULT_FLAGS = {("--jobs", "1"), ("--budget-scale", "1.0"), ("--user", "default")}


def regenerate_after(out: Path) -> None:
    """After ``iters reproduce`` wrote ``out``: a directory of the committed bench/results is followed by
    the reproduction report and README's table."""
    if Path(out).resolve().parent == RESULTS.resolve():
        main(argparse.Namespace(results=str(RESULTS), docs=str(DOCS), readme=str(README), check=False))


reproduce.RESULTS_WRITTEN.append(regenerate_after)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("reproduce-report", help="regenerate the reproduction report (docs/reproduction.md, "
                              "its plots, README's table) from bench/results/repro-*", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default=str(RESULTS), help="folder with the repro-* directories")
    p.add_argument("--docs", default=str(DOCS), help="where reproduction.md and its plots go")
    p.add_argument("--readme", default=str(README), help="README whose reproduction table is rewritten")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a page is not up to date")
    p.set_defaults(func=main)


# ----------------------------------------------------------------------------- reading
def command_of(meta: dict[str, Any]) -> str:
    """The recorded ``iters reproduce`` command without its bookkeeping flags: what reruns the result."""
    words = shlex.split(meta.get("command") or "")
    out: list[str] = []
    i = 0
    while i < len(words):
        w = words[i]
        if w in BOOKKEEPING:
            i += 1 + BOOKKEEPING[w]
            continue
        if i + 1 < len(words) and (w, words[i + 1]) in DEFAULT_FLAGS:
            i += 2
            continue
        out.append(w)
        i += 1
    return " ".join(shlex.quote(w) for w in out)


def load_runs(results: Path) -> list[dict[str, Any]]:
    """Each ``repro-*`` directory with a summary: its name, env, meta, ITERS summary, baselines, rows."""
    runs = []
    for d in sorted(results.glob("repro-*")):
        if not (d / "summary.json").is_file() or not (d / "metrics.json").is_file():
            continue
        summary = json.loads((d / "summary.json").read_text())
        meta = summary.get("meta") or {}
        env = meta.get("env") or d.name.split("-")[1]
        iters = {k: v for k, v in summary.items() if k.startswith("ITERS")}
        if not iters:
            continue
        key = sorted(iters)[0]
        runs.append({"dir": d.name, "env": env, "meta": meta, "label": key, "ours": iters[key],
                     "M_env": summary.get("M_env"), "M_true": summary.get("M_true"),
                     "rows": json.loads((d / "metrics.json").read_text())})
    return runs


def published_at(env: str, lmbda: float, iteration: int) -> dict[str, Any]:
    """The published ITERS figures at ``iteration`` and at the last published iteration: true return and the
    task's metric (mean over seeds), marks per seed until then; M_env and M_true at their last iteration."""
    import numpy as np

    from iters.core.envs.registry import get_task
    from iters.core.reproduce import reference_frames

    frames = reference_frames(env)
    metric = get_task(env).primary_metric
    col = METRIC_REFERENCE_COLUMNS.get(metric or "")
    out: dict[str, Any] = {"metric": metric}
    irs = frames.get("IRS")
    if irs is not None:
        sub = irs[np.isclose(irs["lmbda"], lmbda)]
        last = int(sub["Iteration"].max())
        for name, i in (("at", min(iteration, last)), ("final", last)):
            rows = sub[sub["Iteration"] == i]
            marks = sub[sub["Iteration"] <= i].groupby("seed")["feedback"].sum().mean()
            out[name] = {"iteration": i, "true_return": float(rows["True reward"].mean()),
                         "metric": float(rows[col].mean()) if col in rows else None, "marks": float(marks),
                         "seeds": int(sub["seed"].nunique())}
    for name in ("M_env", "M_true"):
        df = frames.get(name)
        if df is not None:
            rows = df[df["Iteration"] == df["Iteration"].max()]
            out[name] = {"true_return": float(rows["True reward"].mean()),
                         "metric": float(rows[col].mean()) if col in rows else None}
    return out


# ----------------------------------------------------------------------------- rendering
def _f(v: Any, digits: int = 2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _pm(entry: dict[str, Any] | None, key: str) -> str:
    if not entry or entry.get(key) is None:
        return "–"
    std = entry.get(f"{key}_std")
    return _f(entry[key]) + (f" ± {_f(std)}" if std is not None and len(entry.get("seeds", [])) > 1 else "")


def _seeds(ours: dict[str, Any]) -> str:
    n = len(ours.get("seeds", []))
    return f"{n} seed{'s' if n != 1 else ''}"


def _budget(env: str, meta: dict[str, Any], ours: dict[str, Any]) -> str:
    """k × the iterations reached (of the n asked for), beside the paper's k × n."""
    from iters.core.envs.registry import get_task

    done = sorted(set(ours.get("iterations") or []))
    its = "/".join(map(str, done)) if done else "?"
    paper = get_task(env).defaults
    return f"k = {meta.get('k'):,} × {its} of n = {meta.get('n')} (paper {paper['k']:,} × {paper['n']})"


def _row(run: dict[str, Any], pub: dict[str, Any], link_prefix: str) -> list[str]:
    ours, meta, metric = run["ours"], run["meta"], pub.get("metric")
    at = pub.get("at") or {}
    marks = ours.get("marks") or []
    return [f"[`{run['dir']}`]({link_prefix}{run['dir']}/summary.json)",
            f"{len(ours.get('seeds', []))}", _budget(run["env"], meta, ours),
            f"{_pm(ours, 'true_return')}", _f(at.get("true_return")),
            f"{_pm(ours, metric)}" if metric else "–", _f(at.get("metric")),
            f"{_f(ours.get('marks_mean'))} ({'/'.join(map(str, marks))})", _f(at.get("marks")),
            f"`{command_of(meta)}`", (meta.get("date") or "")[:10]]


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def render_page(runs: list[dict[str, Any]]) -> str:
    lines = ["# Reproducing the paper", "",
             "<!-- generated by `iters reproduce-report` from bench/results/repro-*/ and data/reference/; "
             "edits here are overwritten -->", "",
             "Each row is one `iters reproduce` results directory (`bench/results/repro-*/`): ITERS with the "
             "environment's built-in simulated user, headless. *Ours* is the mean ± std over seeds at the last "
             "iteration the run reached; *published* is the reference implementation's figure "
             "(`data/reference/original-eval/`) at that same iteration (the same number of steps only where k is "
             "the paper's), and its marks per seed until then. "
             "The command reruns the row (runs resume from their run directory); `make report` regenerates "
             "this page from the files.", ""]
    for env in ENVS:
        env_runs = [r for r in runs if r["env"] == env]
        if not env_runs:
            continue
        pub_final = published_at(env, LAMBDA[env], 10 ** 6)
        metric = pub_final.get("metric")
        label = METRIC_LABEL.get(metric or "", metric or "")
        final = pub_final.get("final") or {}
        lines += [f"## {env}", "",
                  f"Published (λ = {LAMBDA[env]:g}, {final.get('seeds', '?')} seed(s) of the reference, iteration "
                  f"{final.get('iteration', '?')}): ITERS true return {_f(final.get('true_return'))}, {label} "
                  f"{_f(final.get('metric'))}, {_f(final.get('marks'))} marks per seed; M_env "
                  f"{_f((pub_final.get('M_env') or {}).get('true_return'))}, M_true "
                  f"{_f((pub_final.get('M_true') or {}).get('true_return'))}.", ""]
        rows = []
        for r in env_runs:
            lm = r["meta"].get("lambdas") or [LAMBDA[env]]
            last = max(r["ours"].get("iterations") or [1])
            rows.append(_row(r, published_at(env, float(lm[0]), last), "results/"))
        lines += _table(["results", "seeds", "budget", "true return (ours)", "published", f"{label} (ours)",
                         "published", "marks per seed (ours)", "published", "command", "date"], rows) + [""]
        base = [r for r in env_runs if r.get("M_env") or r.get("M_true")]
        if base:
            lines += ["Baselines trained by the same command (last iteration):", ""]
            lines += _table(["results", "M_env true return", f"M_env {label}", "M_true true return", f"M_true {label}"],
                            [[f"`{r['dir']}`", _pm(r["M_env"], "true_return"), _pm(r["M_env"], metric),
                              _pm(r["M_true"], "true_return"), _pm(r["M_true"], metric)] for r in base]) + [""]
        head = HEADLINE.get(env)
        if head and any(r["dir"] == head for r in env_runs):
            lines += [f"![{env}: true return and {label} per iteration, `{head}` beside the published curves]"
                      f"(reproduction/{head}.png)", ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def render_readme_table(runs: list[dict[str, Any]]) -> str:
    by_dir = {r["dir"]: r for r in runs}
    rows = []
    for env in ENVS:
        r = by_dir.get(HEADLINE.get(env, ""))
        if r is None:
            continue
        last = max(r["ours"].get("iterations") or [1])
        pub = published_at(env, LAMBDA[env], last)
        metric = pub.get("metric")
        label = METRIC_LABEL.get(metric or "", metric or "")
        at = pub.get("at") or {}
        ours = r["ours"]
        rows.append([env, f"{_seeds(ours)}, {_budget(env, r['meta'], ours)}",
                     f"{_pm(ours, 'true_return')} (published {_f(at.get('true_return'))}); {label} "
                     f"{_pm(ours, metric)} ({_f(at.get('metric'))})",
                     f"{_f(ours.get('marks_mean'))} ({_f(at.get('marks'))})",
                     f"`{command_of(r['meta'])}`", f"[summary](bench/results/{r['dir']}/summary.json)"])
    body = _table(["environment", "run", "true return at the last iteration; task metric", "marks per seed",
                   "command", "results"], rows)
    return "\n".join([START, *body, END])


def plot_headlines(runs: list[dict[str, Any]], out: Path) -> list[Path]:
    from iters.core.reproduce import plot

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for r in runs:
        if HEADLINE.get(r["env"]) == r["dir"]:
            path = out / f"{r['dir']}.png"
            plot(r["rows"], path, r["env"], r["meta"])
            paths.append(path)
    return paths


def replace_block(text: str, block: str) -> str:
    if START not in text or END not in text:
        raise ValueError(f"README has no {START} … {END} block")
    a, b = text.index(START), text.index(END) + len(END)
    return text[:a] + block + text[b:]


def main(args: argparse.Namespace) -> int:
    runs = load_runs(Path(args.results))
    docs, readme = Path(args.docs), Path(args.readme)
    page = render_page(runs)
    readme_text = replace_block(readme.read_text(), render_readme_table(runs))
    if args.check:
        stale = [str(p) for p, text in ((docs / "reproduction.md", page), (readme, readme_text))
                 if not p.is_file() or p.read_text() != text]
        if stale:
            print("not up to date (run `iters reproduce-report`): " + ", ".join(stale), file=sys.stderr)
            return 1
        return 0
    docs.mkdir(parents=True, exist_ok=True)
    (docs / "reproduction.md").write_text(page)
    readme.write_text(readme_text)
    plots = plot_headlines(runs, docs / "reproduction")
    print(f"wrote {docs / 'reproduction.md'}, {readme} and {len(plots)} plots from {len(runs)} results directories")
    return 0
