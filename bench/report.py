"""Shared helpers of the benchmark suite and the generator of ``bench/README.md``.

Each bench writes ``bench/results/<name>.json`` with (at least)::

    {"name", "title", "budget", "machine": {...}, "seconds", "config": {...},
     "tables": [{"title", "columns": [...], "rows": [[...], ...]}],
     "targets": [{"item", "target", "measured", "met": true|false|null, "note"}],
     "notes": ["..."], "plots": ["<name>_*.png"], "profile": [["fn", cumtime_s], ...]}

Results written by other scripts without ``tables`` are rendered as a key/value table of their
top-level scalars (and of one level of nested dicts), so any JSON result is shown.

    python bench/report.py            # regenerate the block between the markers in bench/README.md

Only the text between ``<!-- bench:generated:start -->`` and ``<!-- bench:generated:end -->`` is
rewritten; everything else in README.md (hand-written sections) is kept.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

from iters.core.atomic import atomic_write

BENCH_DIR = Path(__file__).resolve().parent
RESULTS_DIR = BENCH_DIR / "results"
README = BENCH_DIR / "README.md"
START = "<!-- bench:generated:start -->"
END = "<!-- bench:generated:end -->"
BUDGETS = ("smoke", "reduced", "full")

# ----------------------------------------------------------------------------- shared helpers


def machine_info() -> dict[str, Any]:
    """nproc, CPU model, memory, load average, date (UTC), versions, git commit."""
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        cpu = platform.processor()
    mem_gb = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem_gb = round(int(line.split()[1]) / 1024 / 1024, 1)
    except OSError:
        pass
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=BENCH_DIR, capture_output=True,
                                text=True, timeout=10).stdout.strip()
    except Exception:  # noqa: BLE001
        commit = ""
    versions: dict[str, str] = {"python": platform.python_version()}
    for mod in ("numpy", "torch", "stable_baselines3", "gymnasium", "highway_env"):
        m = sys.modules.get(mod)
        if m is not None:
            versions[mod] = getattr(m, "__version__", "?")
    return {"nproc": os.cpu_count(), "cpu": cpu, "mem_gb": mem_gb, "loadavg": load,
            "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "platform": platform.platform(), "commit": commit, "versions": versions}


def _busy_loop(seconds: float, barrier: Any, q: Any) -> None:
    barrier.wait()
    t0, x = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        x += 1
    q.put(x)


def busy_loop_rate(n: int, seconds: float, start_method: str = "spawn") -> float:
    """Control: loop iterations/s of n pure-Python busy loops at once (what the machine gives n processes
    right now), to set a measured ratio of n processes to one beside."""
    import multiprocessing as mp

    ctx = mp.get_context(start_method)
    barrier, q = ctx.Barrier(n), ctx.Queue()
    ps = [ctx.Process(target=_busy_loop, args=(seconds, barrier, q)) for _ in range(n)]
    for p in ps:
        p.start()
    total = sum(q.get(timeout=600) for _ in ps)
    for p in ps:
        p.join(timeout=60)
    return total / seconds


def spread(values: Iterable[float]) -> dict[str, float]:
    """median, IQR (q1, q3), min, max and n of a sample."""
    xs = sorted(float(v) for v in values if v is not None and not math.isnan(float(v)))
    if not xs:
        return {"n": 0, "median": float("nan"), "q1": float("nan"), "q3": float("nan"),
                "min": float("nan"), "max": float("nan")}
    if len(xs) >= 2:
        q = statistics.quantiles(xs, n=4, method="inclusive")
        q1, q3 = q[0], q[2]
    else:
        q1 = q3 = xs[0]
    return {"n": len(xs), "median": statistics.median(xs), "q1": q1, "q3": q3, "min": xs[0], "max": xs[-1]}


def fmt_spread(s: dict[str, float], digits: int = 3) -> str:
    """'median [min–max] (n)' for a spread dict."""
    if not s or not s.get("n"):
        return "–"
    f = lambda x: f"{x:.{digits}g}"  # noqa: E731
    if s["n"] == 1:
        return f(s["median"])
    return f"{f(s['median'])} [{f(s['min'])}–{f(s['max'])}] (n={s['n']})"


def loglog_slope(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Least-squares slope of log(y) on log(x) (the growth exponent)."""
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x > 0 and y is not None and y > 0]
    if len(pts) < 2:
        return float("nan")
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx if sxx else float("nan")


def bench_args(description: str, argv: Sequence[str] | None = None,
               extra: Any = None) -> argparse.Namespace:
    """Common CLI: --budget smoke|reduced|full (``--quick`` = reduced), --out DIR, --no-report."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--budget", choices=BUDGETS, default="reduced")
    ap.add_argument("--quick", action="store_true", help="same as --budget reduced")
    ap.add_argument("--out", default=os.environ.get("ITERS_BENCH_OUT") or str(RESULTS_DIR),
                    help="results directory (default $ITERS_BENCH_OUT or bench/results)")
    if extra is not None:
        extra(ap)
    a = ap.parse_args(argv)
    if a.quick:
        a.budget = "reduced"
    return a


def chunk_bench_args(description: str, envs: Sequence[str], argv: Sequence[str] | None = None,
                     more: Any = None) -> tuple[argparse.Namespace, int, int]:
    """``bench_args`` plus --k, --repeats and --envs (and what ``more(parser)`` adds); returns (args, k,
    repeats) with k and repeats taken from the budget unless given (smoke 500 × 1, reduced 2,000 × 3, full
    10,000 × 5)."""
    def extra(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--k", type=int, default=None)
        ap.add_argument("--repeats", type=int, default=None)
        ap.add_argument("--envs", nargs="+", default=list(envs))
        if more is not None:
            more(ap)
    a = bench_args(description, argv, extra=extra)
    k = a.k or {"smoke": 500, "reduced": 2000, "full": 10000}[a.budget]
    repeats = a.repeats or {"smoke": 1, "reduced": 3, "full": 5}[a.budget]
    return a, k, repeats


def bench_command(script: str, argv: Sequence[str] | None = None) -> str:
    """The command that reproduces a result: ``python <script>`` with this process's arguments (or ``argv``)
    except ``--out`` and ``--note`` (where the file went and what was said of it, not how it was measured)."""
    kept, skip = [], False
    for a in sys.argv[1:] if argv is None else argv:
        if skip:
            skip = False
        elif a in ("--out", "--note"):
            skip = True
        elif not a.startswith(("--out=", "--note=")):
            kept.append(a)
    return " ".join([f"python {script}", *kept])


def write_result(name: str, payload: dict[str, Any], out: str | Path | None = None) -> Path:
    """Write ``<out>/<name>.json`` atomically (adds name and machine if missing).

    ``out`` defaults to $ITERS_BENCH_OUT (set by run_all.py for the benches it starts) or bench/results;
    a result written there also regenerates the results page (docs/benchmarks/results.md).
    """
    out = Path(out if out is not None else os.environ.get("ITERS_BENCH_OUT") or RESULTS_DIR)
    out.mkdir(parents=True, exist_ok=True)
    payload = {"name": name, **payload}
    payload.setdefault("machine", machine_info())
    path = out / f"{name}.json"
    atomic_write(path, json.dumps(_finite(json.loads(json.dumps(payload, default=_default))), indent=1, allow_nan=False))
    if out.resolve() == RESULTS_DIR.resolve():
        if str(BENCH_DIR) not in sys.path:
            sys.path.insert(0, str(BENCH_DIR))
        import results_page  # beside this file; imports this module

        results_page.write_page(out)
    return path


def _finite(o: Any) -> Any:
    """NaN/±inf -> None, recursively, so that the file is strict JSON."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_finite(v) for v in o]
    return o


def _default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    return str(o)


def peak_rss_reset() -> bool:
    """Reset the kernel's peak-RSS counter of this process (Linux: write 5 to clear_refs)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def peak_rss_mb() -> float | None:
    """VmHWM (peak resident set since the last reset) of this process, MiB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def rss_mb() -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def profile_top(fn: Any, n: int = 15) -> tuple[Any, list[list[Any]]]:
    """Run ``fn()`` under cProfile; return (its result, top-n [function, cumtime s, tottime s, calls])."""
    import cProfile
    import pstats

    pr = cProfile.Profile()
    res = pr.runcall(fn)
    st = pstats.Stats(pr)
    rows = []
    for (file, line, func), (cc, nc, tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        rows.append([f"{Path(file).name}:{line}({func})", round(ct, 3), round(tt, 3), nc])
    rows.sort(key=lambda r: -r[1])
    by_tot = sorted(rows, key=lambda r: -r[2])[:n]
    return res, {"by_cumtime": rows[:n], "by_tottime": by_tot}  # type: ignore[return-value]


class Timer:
    def __enter__(self) -> "Timer":
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.s = time.perf_counter() - self.t0


# ----------------------------------------------------------------------------- README generation
ORDER = ["shaping_overhead", "adam_foreach", "iteration_overhead", "feedback_scaling", "feedback_processing", "highway_sampling",
         "api_load", "api_load_workers2", "api_load_postgres", "api_under_training", "human_effort", "human_effort_long"]


def _cell(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return f"{v:.4g}"
    if isinstance(v, dict) and "median" in v:
        return fmt_spread(v)
    if isinstance(v, (list, dict)):
        s = json.dumps(v, default=str)
        return s if len(s) < 80 else s[:77] + "..."
    return str(v).replace("|", "\\|").replace("\n", " ")


def _table(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    out = ["| " + " | ".join(str(c).replace("|", "\\|") for c in columns) + " |", "|" + "---|" * len(columns)]
    out += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]
    return out


def _generic_rows(d: dict[str, Any], prefix: str = "", depth: int = 0) -> list[list[Any]]:
    rows: list[list[Any]] = []
    for k, v in d.items():
        if k in ("machine", "name", "title", "notes", "plots", "tables", "targets", "profile"):
            continue
        key = f"{prefix}{k}"
        if isinstance(v, dict) and "median" not in v and depth < 1:
            rows += _generic_rows(v, key + ".", depth + 1)
        elif isinstance(v, (list, dict)) and len(json.dumps(v, default=str)) > 200:
            rows.append([key, f"({type(v).__name__} of {len(v)})"])
        else:
            rows.append([key, v])
    return rows


def render_result(r: dict[str, Any]) -> list[str]:
    name = r.get("name", "?")
    out = [f"### {r.get('title') or name}", ""]
    m = r.get("machine") or {}
    meta = [f"`{name}.json`", f"budget **{r.get('budget', '?')}**"]
    if m.get("date"):
        meta.append(f"run {m['date']}")
    if r.get("seconds") is not None:
        meta.append(f"took {float(r['seconds']):.0f} s")
    if m.get("loadavg"):
        meta.append(f"load avg at start {m['loadavg']}")
    if r.get("command"):
        meta.append(f"command `{r['command']}`")
    out += ["; ".join(meta), ""]
    targets = r.get("targets") or []
    if targets:
        out += _table(["target", "wanted", "measured", "met"],
                      [[t.get("item"), t.get("target"), t.get("measured"), t.get("met")] for t in targets])
        out.append("")
    tables = r.get("tables")
    if not tables and isinstance(r.get("phases"), dict):  # bench/api_load.py's format
        tables = [{"title": "per phase (50 clients, loopback)",
                   "columns": ["phase", "requests", "req/s", "p50 ms", "p95 ms", "p99 ms", "statuses"],
                   "rows": [[k, v.get("requests"), v.get("throughput_rps"), v.get("p50_ms"), v.get("p95_ms"),
                             v.get("p99_ms"), v.get("statuses")] for k, v in r["phases"].items()
                            if isinstance(v, dict)]}]
        rest = {k: v for k, v in r.items() if k != "phases"}
        rows = _generic_rows(rest)
        if rows:
            tables.append({"title": "run", "columns": ["field", "value"], "rows": rows})
    if tables:
        for t in tables:
            if t.get("title"):
                out += [f"**{t['title']}**", ""]
            out += _table(t["columns"], t["rows"])
            out.append("")
    else:
        rows = _generic_rows(r)
        if rows:
            out += _table(["field", "value"], rows)
            out.append("")
    for p in r.get("plots") or []:
        out += [f"![{p}](results/{p})", ""]
    prof = r.get("profile")
    if prof:
        out += ["<details><summary>profile (cProfile, top entries)</summary>", ""]
        items = prof.items() if isinstance(prof, dict) else [("profile", prof)]
        for title, rows in items:
            if isinstance(rows, dict):  # {"by_cumtime": [...], "by_tottime": [...]}
                for sub, rr in rows.items():
                    out += [f"{title} – {sub}", ""] + _table(["function", "cumtime s", "tottime s", "calls"], rr) + [""]
            else:
                out += [f"{title}", ""] + _table(["function", "cumtime s", "tottime s", "calls"], rows) + [""]
        out += ["</details>", ""]
    for n in r.get("notes") or []:
        out.append(f"- {n}")
    if r.get("notes"):
        out.append("")
    return out


def load_results(results_dir: str | Path = RESULTS_DIR) -> list[dict[str, Any]]:
    res = []
    for p in sorted(Path(results_dir).glob("*.json")):
        if p.name.startswith("_"):
            continue
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(d, dict):
            d.setdefault("name", p.stem)
            res.append(d)
    res.sort(key=lambda d: (ORDER.index(d["name"]) if d["name"] in ORDER else len(ORDER), d["name"]))
    return res


def render(results_dir: str | Path = RESULTS_DIR) -> str:
    results = load_results(results_dir)
    lines = [START, "", "<!-- generated by bench/report.py from bench/results/*.json; edits here are overwritten -->", ""]
    run = {}
    rp = Path(results_dir) / "_run_all.json"
    if rp.exists():
        try:
            run = json.loads(rp.read_text())
        except (OSError, json.JSONDecodeError):
            run = {}
    m = run.get("machine") or (results[0].get("machine") if results else None) or machine_info()
    lines += ["## Results (generated)", "",
              f"Machine: {m.get('nproc')} × {m.get('cpu')}, {m.get('mem_gb')} GB RAM, {m.get('platform', '')}; "
              f"shared with other work, so absolute times are noisy: comparisons are ratios of runs interleaved "
              f"in one process, with median [min–max] over repeats.", ""]
    if run:
        total = sum(float(s.get("seconds") or 0) for s in run.get("steps") or [])
        lines += [f"Last `run_all.py` command: `{run.get('command')}` on {m.get('date')} (commit {m.get('commit')}), "
                  f"{float(run.get('seconds', 0)) / 60:.1f} min; the benches below took {total / 60:.1f} min in all.", ""]
        steps = run.get("steps") or []
        if steps:
            lines += _table(["bench", "status", "seconds", "run by"],
                            [[s.get("name"), s.get("status"), s.get("seconds"), s.get("run") or "this command"]
                             for s in steps]) + [""]
    summary = [[r.get("name"), t.get("item"), t.get("target"), t.get("measured"), t.get("met")]
               for r in results for t in (r.get("targets") or [])]
    if summary:
        lines += ["### Targets", ""] + _table(["bench", "target", "wanted", "measured", "met"], summary) + [""]
    for r in results:
        lines += render_result(r)
    lines.append(END)
    return "\n".join(lines) + "\n"


HEADER = """# Benchmarks

`python bench/run_all.py --budget reduced` runs the suite (bounded, < 30 min on the 2-core machine) and
regenerates this file; `--budget full` uses the paper's budgets where it matters (hours).
Each bench also runs alone: `python bench/<name>.py --budget smoke|reduced|full`.

"""


def update_readme(results_dir: str | Path = RESULTS_DIR, readme: str | Path = README) -> Path:
    """Rewrite only the generated block of README.md (created with a header if missing)."""
    readme = Path(readme)
    block = render(results_dir)
    text = readme.read_text() if readme.exists() else HEADER
    if START in text and END in text:
        a = text.index(START)
        b = text.index(END) + len(END)
        rest = text[b:]
        if rest.startswith("\n"):
            rest = rest[1:]
        text = text[:a] + block + rest
    else:
        text = text.rstrip("\n") + "\n\n" + block
    atomic_write(readme, text)
    return readme


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--results", default=str(RESULTS_DIR))
    ap.add_argument("--readme", default=str(README))
    a = ap.parse_args(argv)
    print(update_readme(a.results, a.readme))


if __name__ == "__main__":
    main()
