#!/usr/bin/env python3
"""Run ITERS Studio on one machine: migrate, start the API (serving the UI build) and a worker.

Used by ``make run`` / ``make dev`` and, with ``-- CMD ...``, by the end-to-end stage of ``make test``
(start everything on a throw-away SQLite database and embedded broker, wait until the API answers, run
CMD with ``ITERS_E2E_URL`` set, stop everything, exit with CMD's status).

Ctrl-C (SIGINT) or SIGTERM stops the children: SIGTERM to each process group, SIGKILL after a grace
period. Children die with this supervisor even if it is killed (PR_SET_PDEATHSIG). A worker that exits
on its own is restarted (its leftover pool processes killed first), after 1 s, then 2, 4 ... up to 30 s
while it keeps dying within a minute of its start; each restart is logged. If the API (or Vite) exits,
the others are stopped and the supervisor exits non-zero.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
T0 = float(os.environ.get("ITERS_RUN_T0", time.time()))


def log(msg: str) -> None:
    print(f"[run +{time.time() - T0:5.1f}s] {msg}", flush=True)


def _die_with_parent() -> None:
    os.setsid()
    try:  # Linux: SIGTERM the child when the supervisor goes away
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except OSError:
        pass


class Supervisor:
    RESTART_FIRST_S = 1.0
    RESTART_MAX_S = 30.0
    STABLE_S = 60.0  # a child up this long starts over from the first backoff when it dies

    def __init__(self, grace_s: float) -> None:
        self.children: dict[str, subprocess.Popen] = {}
        self.grace_s = grace_s
        self.stopping = False
        self._specs: dict[str, tuple[list[str], dict[str, str], Path]] = {}
        self._restart: set[str] = set()
        self._started_at: dict[str, float] = {}
        self._backoff: dict[str, float] = {}
        self._due: dict[str, float] = {}  # name -> when a dead restartable child starts again
        self.restarts: dict[str, int] = {}

    def start(self, name: str, cmd: list[str], env: dict[str, str], cwd: Path = ROOT,
              restart: bool = False) -> None:
        """Start a child; with ``restart`` it is started again whenever it exits (see :meth:`tend`)."""
        self._specs[name] = (cmd, env, cwd)
        if restart:
            self._restart.add(name)
        self._spawn(name)

    def _spawn(self, name: str) -> None:
        cmd, env, cwd = self._specs[name]
        proc = subprocess.Popen(cmd, env=env, cwd=cwd, preexec_fn=_die_with_parent)
        log(f"starting {name} (pid {proc.pid}): {' '.join(cmd)}")
        self.children[name] = proc
        self._started_at[name] = time.time()

    def exited(self) -> tuple[str, int] | None:
        """A child that exited and is not restarted (name, exit code), if any."""
        for name, proc in self.children.items():
            rc = proc.poll()
            if rc is not None and name not in self._restart:
                return name, rc
        return None

    def tend(self) -> tuple[str, int] | None:
        """Restart dead restartable children with backoff; return a dead child that is not restarted."""
        now = time.time()
        for name in sorted(self._restart):
            if self.stopping:
                break
            proc = self.children[name]
            if name in self._due:
                if now >= self._due[name]:
                    del self._due[name]
                    self.restarts[name] = self.restarts.get(name, 0) + 1
                    log(f"restarting {name} (restart {self.restarts[name]})")
                    self._spawn(name)
                continue
            rc = proc.poll()
            if rc is None:
                continue
            try:  # pool processes left behind by a killed worker
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            up_s = now - self._started_at.get(name, now)
            wait = self.RESTART_FIRST_S if up_s >= self.STABLE_S else min(
                self.RESTART_MAX_S, self._backoff.get(name, self.RESTART_FIRST_S / 2) * 2)
            self._backoff[name] = wait
            self._due[name] = now + wait
            log(f"{name} (pid {proc.pid}) exited with code {rc} after {up_s:.0f}s; restarting it in {wait:.0f}s")
        return self.exited()

    def stop(self) -> None:
        if self.stopping:
            return
        self.stopping = True
        alive = {n: p for n, p in self.children.items() if p.poll() is None}
        for name, proc in alive.items():
            log(f"stopping {name} (pid {proc.pid})")
            try:  # the main process only: uvicorn and celery stop their own children in order
                os.kill(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.time() + self.grace_s
        for name, proc in alive.items():
            try:
                proc.wait(timeout=max(0.1, deadline - time.time()))
            except subprocess.TimeoutExpired:
                log(f"{name} did not stop within {self.grace_s:.0f}s: killing it")
            try:  # the whole group: uvicorn / celery pool children included
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            proc.wait()
        log("stopped")


def wait_ready(url: str, sup: Supervisor, timeout_s: float) -> bool:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if sup.tend():
            return False
        try:
            with urllib.request.urlopen(url, timeout=2) as resp:
                if resp.status == 200:
                    json.load(resp)
                    return True
        except (urllib.error.URLError, ConnectionError, TimeoutError, ValueError):
            pass
        time.sleep(0.2)
    return False


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--host", default=os.environ.get("ITERS_HOST", "127.0.0.1"))
    ap.add_argument("--port", type=int, default=int(os.environ.get("ITERS_PORT", "8000")))
    ap.add_argument("--var-dir", default=None, help="database, broker and artifacts here (default: ./var)")
    ap.add_argument("--temp", action="store_true", help="use a fresh temporary var dir, removed at the end")
    ap.add_argument("--workers", type=int, default=int(os.environ.get("ITERS_LOCAL_WORKERS", "1")))
    ap.add_argument("--concurrency", type=int, default=int(os.environ.get("ITERS_WORKER_CONCURRENCY", "1")))
    ap.add_argument("--no-worker", action="store_true")
    ap.add_argument("--reload", action="store_true", help="uvicorn --reload (make dev)")
    ap.add_argument("--vite", action="store_true", help="also run the Vite dev server (make dev)")
    ap.add_argument("--ready-timeout", type=float, default=120.0)
    ap.add_argument("--grace", type=float, default=10.0, help="seconds to wait after SIGTERM before SIGKILL")
    ap.add_argument("cmd", nargs=argparse.REMAINDER, help="-- CMD ...: run once ready, then stop")
    args = ap.parse_args(argv)
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd

    env = dict(os.environ)
    bindir = Path(sys.executable).parent
    env["PATH"] = f"{bindir}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONUNBUFFERED"] = "1"
    tmp = None
    var_dir = Path(args.var_dir).resolve() if args.var_dir else None
    if args.temp:
        tmp = Path(tempfile.mkdtemp(prefix="iters-run-"))
        var_dir = tmp
    if var_dir is not None:
        var_dir.mkdir(parents=True, exist_ok=True)
        env["ITERS_DATABASE_URL"] = f"sqlite:///{var_dir / 'iters.db'}"
        env["ITERS_BROKER_URL"] = env.get("ITERS_E2E_BROKER_URL") or f"sqla+sqlite:///{var_dir / 'broker.db'}"
        env["ITERS_ARTIFACTS_DIR"] = str(var_dir / "artifacts")
    env["ITERS_HOST"], env["ITERS_PORT"] = args.host, str(args.port)

    import socket

    with socket.socket() as probe:
        if probe.connect_ex((args.host, args.port)) == 0:
            log(f"port {args.port} on {args.host} is already in use: stop that server or pick another port "
                f"(make run PORT=8001, or --port)")
            return 1
    iters = [sys.executable, "-m", "iters.cli"]
    sup = Supervisor(args.grace)
    stop_signal: list[int] = []

    def on_signal(signum, _frame):
        stop_signal.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    # `iters serve` migrates the database before it binds; the worker starts meanwhile (a task needs the
    # API, hence the migrated schema; its recovery sweep waits for the tables, iters_worker.recovery).
    serve = iters + ["serve"] + (["--reload"] if args.reload else [])
    sup.start("api", serve, env)
    if not args.no_worker:
        for i in range(args.workers):
            name = f"worker{i + 1}" if args.workers > 1 else "worker"
            sup.start(name, [sys.executable, "-m", "celery", "-A", "iters_worker.app", "worker",
                             "--loglevel=INFO", f"--concurrency={args.concurrency}",
                             f"--hostname={name}@%h", "-Q", "training"], env, restart=True)
    if args.vite:
        sup.start("vite", ["npm", "run", "dev", "--", "--host", "127.0.0.1", "--port", "5173", "--strictPort"],
                  dict(env, ITERS_API_URL=f"http://{args.host}:{args.port}"), cwd=ROOT / "frontend")

    base = f"http://{args.host}:{args.port}"
    rc = 0
    try:
        if not wait_ready(f"{base}/api/v1/envs", sup, args.ready_timeout) and not stop_signal:
            dead = sup.exited()
            log(f"the API did not come up: {dead[0]} exited with {dead[1]}" if dead else
                f"the API did not answer GET /api/v1/envs within {args.ready_timeout:.0f}s")
            return 1
        if stop_signal:
            return 0
        ui = (ROOT / "frontend" / "dist" / "index.html").is_file() or bool(os.environ.get("ITERS_STATIC_DIR"))
        log(f"ITERS Studio is up: {base}/" + ("" if ui else "  (UI not built: API only)"))
        log(f"API: {base}/api/v1/envs   docs: {base}/api/v1/docs   Ctrl-C stops everything")
        if "vite" in sup.children:
            log("UI with hot reload (Vite dev server, proxies /api here): http://127.0.0.1:5173/")
        if cmd:
            log(f"running: {' '.join(cmd)}")
            cenv = dict(env, ITERS_E2E_URL=base)
            proc = subprocess.Popen(cmd, env=cenv, cwd=ROOT / "frontend" if cmd[0] in ("npm", "npx") else ROOT,
                                    preexec_fn=_die_with_parent)
            while proc.poll() is None and not stop_signal:
                sup.tend()
                time.sleep(0.2)
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait()
            rc = proc.returncode if not stop_signal else 130
            log(f"{cmd[0]} finished with exit code {rc}")
            return rc
        while not stop_signal:
            dead = sup.tend()
            if dead:
                log(f"{dead[0]} exited with code {dead[1]}; stopping the rest")
                return dead[1] or 1
            time.sleep(0.3)
        return 0
    finally:
        sup.stop()
        if tmp is not None and not os.environ.get("ITERS_KEEP_TEMP"):
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
