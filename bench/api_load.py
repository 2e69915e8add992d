"""Load benchmark of the REST API on loopback: GET .../trajectories and POST .../marks, 50 clients.

Seeds a database with one run whose iteration awaits feedback with m=10 trajectories of 50 steps
(GridWorld features and frames), starts ``uvicorn iters.api.app:create_app`` on 127.0.0.1 in a
subprocess, and drives it with 50 concurrent keep-alive HTTP/1.1 connections (a minimal asyncio
client, so the load generator costs little CPU on this 2-core machine). Two phases per endpoint:

* ``open``: a fixed offered load (``--rate`` requests/s in total, spread over the 50 clients); the
  latency percentiles at that rate are what a user sees. Latency is measured from the scheduled send
  time, so a server that falls behind is charged for the queueing (no coordinated omission).
GETs send ``Accept-Encoding: gzip`` as browsers do (``get_trajectories``) or not
(``get_trajectories_identity``, ~125 kB uncompressed per answer).

* ``closed``: every client sends its next request as soon as the previous answer arrived; this gives
  the saturation throughput (latency then equals queueing: 50 / throughput).

Bounded: each phase stops after ``--seconds`` or ``--max-requests``, whichever comes first.
Usage: ``python bench/api_load.py [--seconds 10] [--rate 300] [--workers 1] [--db-url URL]``.
Writes ``bench/results/api_load.json`` (and prints a Markdown table).

API processes side by side: ``--processes 1 2`` runs the whole plan once per count of uvicorn worker
processes (each on a fresh database seeded the same way), in that order, and writes
``bench/results/api_load_processes.json`` with a table of GET trajectories (gzip) and POST marks per
count against the targets (50 clients: GET p99 ≤ 100 ms and ≥ 500 req/s, POST p99 ≤ 100 ms). ``--quick``
is a short smoke of it (1.5 s per phase, closed loop only, GET with gzip and POST marks): it shows the
bench works, its figures are not the measurement. The server takes any number of marks on the one
iteration (``ITERS_MAX_MARKS_PER_ITERATION`` lifted), so POST measures the write path, not the 409.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLIENTS = 50


def seed(url: str, m: int = 10, T: int = 50) -> tuple[int, list[int]]:
    """Create the local user, a GridWorld run and iteration 1 awaiting feedback with m trajectories."""
    from iters.core.spec import Trajectory
    from iters.store import iterations as it_repo
    from iters.store import runs as runs_repo
    from iters.store import users as users_repo
    from iters.store.db import make_engine, make_session_factory
    from iters.store.migrate import upgrade_db

    upgrade_db(url)
    engine = make_engine(url)
    rng = np.random.default_rng(0)
    with make_session_factory(engine)() as s:
        user = users_repo.ensure_local_user(s)
        s.commit()
        run = runs_repo.create_run(s, user.id, env="gridworld", env_kwargs={}, k=20000, n=50, m=m, l=5,
                                   p=10000, lmbda=0.1, dqn={})
        s.commit()
        trajs = []
        for _ in range(m):
            states = rng.integers(0, 5, size=(T + 1, 5)).astype(np.float32)
            trajs.append(Trajectory(
                states=states, actions=rng.integers(0, 2, size=T), env_rewards=-np.ones(T),
                true_rewards=-np.ones(T), train_rewards=-np.ones(T) + rng.normal(0, 0.01, T),
                frames=[{"agent": [int(x[0]), int(x[1])], "goal": [int(x[2]), int(x[3])],
                         "orient": int(x[4]), "size": 5} for x in states]))
        rows = it_repo.save_summary(s, run.id, 1, trajs)
        it_repo.set_iteration_status(s, run.id, 1, "awaiting_feedback")
        ids = [r.id for r in rows]
        run_id = run.id
    engine.dispose()
    return run_id, ids


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Conn:
    """One keep-alive HTTP/1.1 connection (Content-Length bodies only, as uvicorn answers)."""

    def __init__(self, port: int, gzip: bool = True) -> None:
        self.port = port
        self.accept = "Accept-Encoding: gzip\r\n" if gzip else ""
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def open(self) -> None:
        self.reader, self.writer = await asyncio.open_connection("127.0.0.1", self.port, limit=1 << 22)

    async def request(self, method: str, path: str, body: bytes = b"") -> tuple[int, int]:
        assert self.reader is not None and self.writer is not None
        head = (f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: {len(body)}\r\n"
                f"Content-Type: application/json\r\n{self.accept}\r\n").encode()
        self.writer.write(head + body)
        await self.writer.drain()
        status_line = await self.reader.readline()
        status = int(status_line.split()[1])
        length = 0
        while True:
            line = await self.reader.readline()
            if line in (b"\r\n", b""):
                break
            if line[:15].lower() == b"content-length:":
                length = int(line[15:])
        await self.reader.readexactly(length)
        return status, length

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            try:
                await self.writer.wait_closed()
            except Exception:
                pass


def percentiles(lat_ms: list[float]) -> dict[str, float]:
    a = np.asarray(lat_ms)
    return {"p50_ms": float(np.percentile(a, 50)), "p95_ms": float(np.percentile(a, 95)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()), "mean_ms": float(a.mean())}


async def phase(port: int, make_request: Any, mode: str, seconds: float, max_requests: int,
                rate: float, gzip: bool = True) -> dict[str, Any]:
    """Run one phase with CLIENTS connections; returns throughput, latency percentiles, errors."""
    conns = [Conn(port, gzip) for _ in range(CLIENTS)]
    await asyncio.gather(*(c.open() for c in conns))
    lat: list[float] = []
    statuses: dict[int, int] = {}
    sizes: list[int] = []
    issued = 0
    start = time.perf_counter()
    deadline = start + seconds
    interval = CLIENTS / rate if mode == "open" else 0.0

    async def client(i: int, conn: Conn) -> None:
        nonlocal issued
        k = 0
        while True:
            if mode == "open":
                scheduled = start + (i / CLIENTS) * interval + k * interval
                if scheduled >= deadline:
                    return
                delay = scheduled - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
            else:
                scheduled = time.perf_counter()
                if scheduled >= deadline:
                    return
            if issued >= max_requests:
                return
            issued += 1
            method, path, body = make_request(i, k)
            status, size = await conn.request(method, path, body)
            done = time.perf_counter()
            lat.append((done - scheduled) * 1000)
            statuses[status] = statuses.get(status, 0) + 1
            sizes.append(size)
            k += 1

    await asyncio.gather(*(client(i, c) for i, c in enumerate(conns)))
    elapsed = time.perf_counter() - start
    await asyncio.gather(*(c.close() for c in conns))
    return {"mode": mode, "clients": CLIENTS, "gzip": gzip, "offered_rps": rate if mode == "open" else None,
            "requests": len(lat), "seconds": round(elapsed, 3), "throughput_rps": len(lat) / elapsed,
            "statuses": {str(k): v for k, v in sorted(statuses.items())},
            "response_bytes": int(statistics.mean(sizes)) if sizes else 0, **percentiles(lat)}


def cpu_seconds(root_pid: int) -> float:
    """User+system CPU seconds of the server process and its children (uvicorn workers)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        pid, ppid = int(entry.name), int(fields[1])
        if pid == root_pid or ppid == root_pid:
            total += (int(fields[11]) + int(fields[12])) / tick
    return total


def start_server(url: str, port: int, workers: int) -> subprocess.Popen[bytes]:
    env = {**os.environ, "ITERS_DATABASE_URL": url, "ITERS_HOST": "127.0.0.1", "ITERS_AUTH_REQUIRED": "false",
           "ITERS_MAX_MARKS_PER_ITERATION": str(10**9)}
    env.pop("ITERS_STATIC_DIR", None)
    cmd = [sys.executable, "-m", "uvicorn", "iters.api.app:create_app", "--factory", "--host", "127.0.0.1",
           "--port", str(port), "--workers", str(workers), "--log-level", "warning", "--no-access-log"]
    proc = subprocess.Popen(cmd, env=env, cwd=str(ROOT))
    for _ in range(300):
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return proc
        except OSError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("uvicorn did not start")


def machine() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "loadavg_before": os.getloadavg()}


async def main_async(args: argparse.Namespace, workers: int | None = None) -> dict[str, Any]:
    workers = args.workers if workers is None else workers
    tmp = Path(tempfile.mkdtemp(prefix="iters-bench-"))
    url = args.db_url or f"sqlite:///{tmp / 'bench.db'}"
    run_id, traj_ids = seed(url)
    port = free_port()
    proc = start_server(url, port, workers)
    results: dict[str, Any] = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                               "machine": machine(), "database": url.split(":", 1)[0],
                               "uvicorn_workers": workers, "phases": {}}
    try:
        get_path = f"/api/v1/runs/{run_id}/iterations/1/trajectories"

        def get_req(i: int, k: int) -> tuple[str, str, bytes]:
            return "GET", get_path, b""

        mark_path = f"/api/v1/runs/{run_id}/iterations/1/marks"

        def mark_req(i: int, k: int) -> tuple[str, str, bytes]:
            start = (i + k) % 45
            kind = ({"kind": "action"}, {"kind": "feature", "features": ["agent_x", "orient"]},
                    {"kind": "rule", "rule": "COUNT(action >= 0) >= 1"})[(i + k) % 3]  # holds on any steps
            body = {"trajectory_id": traj_ids[i % len(traj_ids)], "start_step": start,
                    "end_step": start + (k % 5), "explanation": kind}
            return "POST", mark_path, json.dumps(body).encode()

        # warm-up (fills the trajectory caches of every process, warms imports and pools)
        await phase(port, get_req, "closed", 1.0, 200 * workers, args.rate)
        if not args.quick:
            await phase(port, get_req, "closed", 1.0, 200, args.rate, False)
        await phase(port, mark_req, "closed", 1.0, 100, args.rate)
        plan = [("get_trajectories", get_req, True), ("get_trajectories_identity", get_req, False),
                ("post_marks", mark_req, True)]
        modes = ("closed",) if args.quick else ("open", "closed")
        for name, fn, gz in plan:
            if args.quick and not gz:
                continue
            for mode in modes:
                cpu0, own0, load0 = cpu_seconds(proc.pid), time.process_time(), os.getloadavg()[0]
                res = await phase(port, fn, mode, args.seconds, args.max_requests, args.rate, gz)
                res["server_cpu_ms_per_request"] = (cpu_seconds(proc.pid) - cpu0) * 1000 / max(1, res["requests"])
                res["client_cpu_ms_per_request"] = (time.process_time() - own0) * 1000 / max(1, res["requests"])
                res["loadavg_1m"] = [load0, os.getloadavg()[0]]
                results["phases"][f"{name}/{mode}"] = res
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    return results


def to_markdown(res: dict[str, Any]) -> str:
    m = res["machine"]
    lines = [f"{res['date']} · {m['cpu']} · {m['cores']} cores · Python {m['python']} · "
             f"{res['database']} · uvicorn workers {res['uvicorn_workers']} · 50 clients",
             "", "| endpoint / load | requests | throughput req/s | p50 ms | p95 ms | p99 ms | server CPU ms/req | load avg | statuses |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, p in res["phases"].items():
        load = f"open {p['offered_rps']:.0f} req/s" if p["mode"] == "open" else "closed loop"
        lines.append(f"| {name.split('/')[0]} ({load}) | {p['requests']} | {p['throughput_rps']:.0f} | "
                     f"{p['p50_ms']:.1f} | {p['p95_ms']:.1f} | {p['p99_ms']:.1f} | "
                     f"{p['server_cpu_ms_per_request']:.2f} | {p['loadavg_1m'][1]:.1f} | {p['statuses']} |")
    return "\n".join(lines)


# the targets, 50 clients on loopback
TARGETS = (("get_trajectories/closed", "p99_ms", "≤", 100.0), ("get_trajectories/closed", "throughput_rps", "≥", 500.0),
           ("post_marks/closed", "p99_ms", "≤", 100.0))


def _command() -> str:
    sys.path.insert(0, str(ROOT / "bench"))
    import report

    return report.bench_command("bench/api_load.py")


def compare(runs: dict[int, dict[str, Any]], args: argparse.Namespace, seconds: float) -> dict[str, Any]:
    """The runs with 1, 2 ... API processes side by side, in bench/report.py's format."""
    rows, targets = [], []
    for n, res in runs.items():
        for name, p in res["phases"].items():
            load = f"open {p['offered_rps']:.0f} req/s" if p["mode"] == "open" else "closed loop"
            rows.append([n, name.split("/")[0], load, p["requests"], round(p["throughput_rps"]), round(p["p50_ms"], 1),
                         round(p["p99_ms"], 1), round(p["server_cpu_ms_per_request"], 2), p["statuses"]])
        for phase_name, key, op, bound in TARGETS:
            got = res["phases"].get(phase_name, {}).get(key)
            met = None if got is None or args.quick else (got <= bound if op == "≤" else got >= bound)
            targets.append({"item": f"{n} API process{'es' if n > 1 else ''}: {phase_name} {key}",
                            "target": f"{op} {bound:g}", "measured": None if got is None else round(got, 1),
                            "met": met})
    first = next(iter(runs.values()))
    notes = [f"{CLIENTS} keep-alive clients on loopback; {first['database']}; each count on a fresh database seeded "
             "alike; the load generator runs on the same machine as the server."]
    notes += list(getattr(args, "note", None) or [])
    if args.quick:
        notes.append("--quick: a short smoke of the bench (closed loop, 1.5 s per phase) on a busy machine; not a "
                     "measurement (targets not judged).")
    return {"title": "API processes side by side: GET trajectories and POST marks, 50 clients",
            "budget": "smoke" if args.quick else "full", "seconds": seconds,
            "command": _command(),
            "config": {"processes": list(runs), "seconds_per_phase": args.seconds, "rate": args.rate,
                       "clients": CLIENTS, "quick": bool(args.quick)},
            "runs": {str(n): r for n, r in runs.items()},
            "tables": [{"title": "per API process count",
                        "columns": ["processes", "endpoint", "load", "requests", "req/s", "p50 ms", "p99 ms",
                                    "server CPU ms/req", "statuses"], "rows": rows}],
            "targets": targets, "notes": notes}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=None, help="per phase (default 10, --quick 1.5)")
    ap.add_argument("--max-requests", type=int, default=20000, help="per phase (default %(default)s)")
    ap.add_argument("--rate", type=float, default=300.0, help="offered load of the open phases, req/s")
    ap.add_argument("--workers", type=int, default=1, help="uvicorn worker processes")
    ap.add_argument("--processes", type=int, nargs="+", default=None,
                    help="API process counts to run side by side (writes api_load_processes.json)")
    ap.add_argument("--quick", action="store_true", help="short smoke: closed loop only, 1.5 s per phase")
    ap.add_argument("--db-url", default=None, help="database (default: a fresh SQLite file per run)")
    ap.add_argument("--note", action="append", default=[], help="a note for the result (e.g. the machine's state)")
    ap.add_argument("--out", default=None, help="result file (default bench/results/api_load.json, "
                    "or api_load_processes.json with --processes)")
    args = ap.parse_args()
    if args.seconds is None:
        args.seconds = 1.5 if args.quick else 10.0
    if args.processes:
        if args.db_url:
            ap.error("--processes seeds a fresh SQLite database per count; leave out --db-url")
        sys.path.insert(0, str(ROOT / "bench"))
        import report

        t0 = time.perf_counter()
        runs = {n: asyncio.run(main_async(args, n)) for n in args.processes}
        payload = compare(runs, args, time.perf_counter() - t0)
        out = Path(args.out) if args.out else ROOT / "bench" / "results" / "api_load_processes.json"
        print(report.write_result(out.stem, payload, out.parent))
        for r in runs.values():
            print(to_markdown(r))
        return 0
    args.out = args.out or str(ROOT / "bench" / "results" / "api_load.json")
    res = asyncio.run(main_async(args))
    res["command"] = _command()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(to_markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
