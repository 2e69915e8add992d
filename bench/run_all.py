"""The benchmark suite's single entry point: runs every bench, then regenerates the results page.

    python bench/run_all.py --budget reduced     # `make bench`; bounded, < 30 min on the 2-core machine
    python bench/run_all.py --budget full        # the paper's budgets where it matters (hours)
    python bench/run_all.py --only highway_sampling iteration_overhead

Each bench runs in its own process (``python bench/<name>.py --budget B --out DIR``) with a time limit,
so one failing or slow bench does not stop the others; the exit code is 1 if any failed. Results go
to ``DIR/<name>.json`` (default bench/results), the run's own record to ``DIR/_run_all.json``.

API under load while a worker trains: bench/api_load.py runs three times - alone, while a
background process trains a DQN (chunked, as the worker does, on GridWorld), alone again - and
``api_under_training`` puts them side by side (bench/results/api_load.json is left to api_load.py's own runs).
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report  # noqa: E402
import results_page  # noqa: E402

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent

# (name, script, per-budget extra args, per-budget time limit in seconds)
STEPS: list[tuple[str, str, dict[str, list[str]], dict[str, int]]] = [
    ("shaping_overhead", "shaping_overhead.py", {}, {"smoke": 300, "reduced": 480, "full": 3600}),
    ("feedback_processing", "feedback_processing.py", {}, {"smoke": 300, "reduced": 300, "full": 1800}),
    ("feedback_scaling", "feedback_scaling.py", {}, {"smoke": 300, "reduced": 420, "full": 3600}),
    ("highway_sampling", "highway_sampling.py", {}, {"smoke": 300, "reduced": 300, "full": 1800}),
    ("iteration_overhead", "iteration_overhead.py", {}, {"smoke": 300, "reduced": 660, "full": 7200}),
    ("human_effort", "human_effort.py", {}, {"smoke": 300, "reduced": 420, "full": 12 * 3600}),
    # bench/api_load.py alone, with a trainer, alone again (A, T, A); api_load.json stays the API bench's own run
    ("api_under_training", "api_load.py", {}, {"smoke": 120, "reduced": 150, "full": 600}),
]
API_SECONDS = {"smoke": 1.0, "reduced": 5.0, "full": 10.0}

TRAINER = r"""
import sys, time
from stable_baselines3.common.monitor import Monitor
from iters.core.envs.registry import get_task
from iters.core.training import build_model, train_chunk
from iters.core.reward_model import configure_torch_threads
configure_torch_threads(1)
deadline = time.monotonic() + float(sys.argv[1])
task = get_task("gridworld")
model = build_model(task, Monitor(task.make_env()), 0)
i, steps = 0, 0
print("trainer: started", flush=True)
while time.monotonic() < deadline:
    i += 1
    t0 = time.perf_counter()
    train_chunk(model, 500, i)
    steps += 500
    print(f"trainer: chunk {i} {500 / (time.perf_counter() - t0):.0f} steps/s", flush=True)
"""


def _python() -> str:
    venv = ROOT / ".venv" / "bin" / "python"
    return str(venv) if venv.exists() else sys.executable


def _run(cmd: list[str], timeout: int, log: Path) -> tuple[str, float]:
    t0 = time.perf_counter()
    with log.open("w") as f:
        f.write("$ " + shlex.join(cmd) + "\n")
        f.flush()
        p = subprocess.Popen(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                             env={**os.environ, "ITERS_BENCH_OUT": str(log.parent.parent)})
        try:
            rc = p.wait(timeout=timeout)
            status = "ok" if rc == 0 else f"failed (exit {rc})"
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGTERM)  # its own session: the bench and the processes it started
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            status = f"timeout ({timeout} s)"
    return status, time.perf_counter() - t0


def _api_summary(before: dict[str, Any] | None, loaded: dict[str, Any] | None, after: dict[str, Any] | None,
                 trainer_log: str) -> dict[str, Any]:
    """Runs alone before and after bracket the run with a trainer (A, T, A), so a drift in load shows."""
    ph = lambda d: (d or {}).get("phases", {})  # noqa: E731
    rows = []
    for phase in sorted(set(ph(before)) | set(ph(loaded)) | set(ph(after))):
        a, b, c = ph(before).get(phase, {}), ph(loaded).get(phase, {}), ph(after).get(phase, {})
        for key, label in (("throughput_rps", "req/s"), ("p50_ms", "p50 ms"), ("p95_ms", "p95 ms"),
                           ("p99_ms", "p99 ms")):
            alone = [x.get(key) for x in (a, c) if x.get(key) is not None]
            t = b.get(key)
            rows.append([phase, label, a.get(key), c.get(key), t,
                         t / (sum(alone) / len(alone)) if alone and t is not None and sum(alone) else None])
    speeds = [float(x.split()[-2]) for x in trainer_log.splitlines() if x.startswith("trainer: chunk")]
    return {"title": "API under load (50 clients, loopback), alone and while a worker trains",
            "phases_training": ph(loaded), "phases_alone_after": ph(after),
            "tables": [{"title": "alone (before) → while a DQN trains in another process → alone (after)",
                        "columns": ["phase", "figure", "alone before", "alone after", "while training",
                                    "training / mean alone"], "rows": rows},
                       {"title": "background trainer (GridWorld DQN chunks of 500 steps, as a worker trains)",
                        "columns": ["chunks", "steps/s"], "rows": [[len(speeds), report.spread(speeds)]]}],
            "notes": ["The trainer is a separate process running iters.core.training chunks for the whole loaded run; "
                      "on 2 cores it takes one core from the API server and the load generator.",
                      "The runs alone before and after bracket the loaded one (A, T, A), so a change of the machine's "
                      "load during the three shows as a difference between 'before' and 'after'.",
                      "Per-phase figures of the runs alone are in logs/api_load_before.json and logs/api_load_after.json."]}


def _merge(earlier: list[dict[str, Any]], now: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The suite's order, each bench's latest record."""
    by = {s["name"]: s for s in earlier}
    by.update({s["name"]: s for s in now})
    names = [n for n, *_ in STEPS] + [n for n in by if n not in {m for m, *_ in STEPS}]
    return [by[n] for n in names if n in by]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget", choices=report.BUDGETS, default="reduced")
    ap.add_argument("--quick", action="store_true", help="same as --budget reduced (what `make bench` passes)")
    ap.add_argument("--out", default=str(report.RESULTS_DIR))
    ap.add_argument("--only", nargs="+", default=None, help="names of the benches to run")
    ap.add_argument("--skip", nargs="+", default=[], help="names of the benches to skip")
    ap.add_argument("--no-readme", action="store_true",
                    help="do not regenerate the results page (docs/benchmarks/results.md, or DIR/RESULTS.md)")
    ap.add_argument("--max-minutes", type=float, default=None,
                    help="wall-clock cap of the whole suite (default: 29 for reduced, none otherwise); "
                         "each bench's limit is cut to what is left, and benches are skipped when < 1 min is left")
    a = ap.parse_args(argv)
    if a.quick:
        a.budget = "reduced"
    cap = a.max_minutes if a.max_minutes is not None else (29.0 if a.budget == "reduced" else None)
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    py = _python()
    machine = report.machine_info()
    t_all = time.perf_counter()
    steps: list[dict[str, Any]] = []
    failed = False
    earlier: list[dict[str, Any]] = []  # with --only: keep the record of the benches not rerun now
    if a.only and (out / "_run_all.json").exists():
        try:
            prev = json.loads((out / "_run_all.json").read_text())
            earlier = [dict(s, run=prev.get("command")) for s in prev.get("steps", []) if s.get("name") not in a.only]
        except (OSError, json.JSONDecodeError):
            earlier = []
    cmd_line = "python bench/run_all.py --budget " + a.budget + (f" --out {a.out}" if a.out != str(report.RESULTS_DIR) else "")
    for name, script, extra, limits in STEPS:
        if (a.only and name not in a.only) or name in a.skip:
            continue
        path = BENCH / script
        if not path.exists():
            steps.append({"name": name, "status": f"missing ({script} not in bench/)", "seconds": 0.0})
            print(f"== {name}: missing {script}", flush=True)
            continue
        limit = limits[a.budget]
        if cap is not None:
            left = cap * 60 - (time.perf_counter() - t_all) - 30  # 30 s for the results page
            if left < 60:
                steps.append({"name": name, "status": f"skipped (suite cap {cap:g} min reached)", "seconds": 0.0})
                print(f"== {name}: skipped, suite cap reached", flush=True)
                failed = True
                continue
            limit = int(min(limit, left))
        if script == "api_load.py":
            cmd = [py, str(path), "--seconds", str(API_SECONDS[a.budget]), "--out", str(out / f"{name}.json")]
        else:
            cmd = [py, str(path), "--budget", a.budget, "--out", str(out)] + extra.get(a.budget, [])
        print(f"== {name}: {shlex.join(cmd[1:])} (limit {limit} s)", flush=True)
        trainer = None
        tlog = logs / "trainer.log"
        if name == "api_under_training":
            before_path = logs / "api_load_before.json"
            st0, secs0 = _run([py, str(path), "--seconds", str(API_SECONDS[a.budget]), "--out", str(before_path)],
                              limit, logs / "api_load_before.log")
            tf = tlog.open("w")
            trainer = subprocess.Popen([py, "-c", TRAINER, str(limit)], cwd=ROOT, stdout=tf, stderr=subprocess.STDOUT)
            time.sleep(8.0)  # let it import torch/SB3 and start training before the load begins
        try:
            status, secs = _run(cmd, limit, logs / f"{name}.log")
        finally:
            if trainer is not None:
                trainer.terminate()
                try:
                    trainer.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    trainer.kill()
                    trainer.wait()
        if name == "api_under_training" and status == "ok":
            after_path = logs / "api_load_after.json"
            st2, secs2 = _run([py, str(path), "--seconds", str(API_SECONDS[a.budget]), "--out", str(after_path)],
                              limit, logs / "api_load_after.log")
            secs += secs0 + secs2
            try:
                plain = json.loads(before_path.read_text()) if st0 == "ok" else None
                loaded = json.loads((out / f"{name}.json").read_text())
                after = json.loads(after_path.read_text()) if st2 == "ok" else None
                summary = _api_summary(plain, loaded, after, tlog.read_text())
                summary.update({"budget": a.budget, "machine": loaded.get("machine") or machine, "seconds": secs,
                                "command": f"python bench/api_load.py --seconds {API_SECONDS[a.budget]} "
                                           "(with a DQN training in the background)"})
                report.write_result(name, summary, out)
            except Exception as e:  # noqa: BLE001
                status = f"failed to summarise: {e}"
        failed |= not status.startswith("ok")
        steps.append({"name": name, "status": status, "seconds": round(secs, 1), "log": f"logs/{name}.log"})
        print(f"== {name}: {status} in {secs:.0f} s", flush=True)
        (out / "_run_all.json").write_text(json.dumps({
            "command": cmd_line, "budget": a.budget, "machine": machine, "steps": _merge(earlier, steps),
            "seconds": time.perf_counter() - t_all, "finished": False}, indent=1))
    total = time.perf_counter() - t_all
    (out / "_run_all.json").write_text(json.dumps({
        "command": cmd_line, "budget": a.budget, "machine": machine, "steps": _merge(earlier, steps), "seconds": total,
        "finished": True, "loadavg_end": list(os.getloadavg())}, indent=1))
    if not a.no_readme:
        page = results_page.PAGE if out == report.RESULTS_DIR.resolve() else out / "RESULTS.md"
        print(f"wrote {results_page.write_page(out, page)}")
    print(f"suite: {len(steps)} benches in {total / 60:.1f} min; " + ("some FAILED" if failed else "all ok"), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
