"""`iters serve` with two API processes (ITERS_API_WORKERS=2) on one SQLite database: what one process
caches never outlives what the database says. Fresh connections land on either process; a rotated token
is refused by both at once, a run created through one is read and stopped through the others, and an
event stream opened on one sees the stop made through another."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _call(url: str, token: str, method: str = "GET", body: dict | None = None) -> tuple[int, dict]:
    """One request on a fresh connection (urllib does not keep connections alive)."""
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(url, data=data, method=method, headers={
        "Authorization": f"Bearer {token}", "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=20) as r:
            return r.status, json.loads(r.read() or b"{}")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


def _answers(url: str, token: str) -> bool:
    try:
        return _call(url, token)[0] == 200
    except OSError:
        return False


def _api_processes(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                cmd = (d / "cmdline").read_bytes()
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid and b"spawn_main" in cmd:
                kids.append(int(d.name))
    return kids


def test_two_api_processes_share_what_the_database_says(tmp_path: Path) -> None:
    port = _port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ITERS_")}
    env.update(ITERS_API_WORKERS="2", ITERS_AUTH_REQUIRED="true", ITERS_SECRET_KEY="two-processes-secret-0123",
               ITERS_DATABASE_URL=f"sqlite:///{tmp_path / 'iters.db'}",
               ITERS_BROKER_URL=f"sqla+sqlite:///{tmp_path / 'broker.db'}", ITERS_PORT=str(port),
               ITERS_ARTIFACTS_DIR=str(tmp_path / "artifacts"))
    cli = [sys.executable, "-m", "iters.cli"]
    token = subprocess.run(cli + ["user", "create", "alice"], env=env, cwd=tmp_path, capture_output=True,
                           text=True, timeout=60, check=True).stdout.strip()
    server = subprocess.Popen(cli + ["serve", "--no-ui"], env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{port}/api/v1"
    try:
        deadline = time.time() + 90
        while not (len(_api_processes(server.pid)) == 2 and _answers(f"{base}/envs", token)):
            assert server.poll() is None, server.stdout.read()
            assert time.time() < deadline, "the API did not start"
            time.sleep(0.3)
        assert len(_api_processes(server.pid)) == 2
        # every process caches the token ...
        assert {_call(f"{base}/runs", token)[0] for _ in range(30)} == {200}
        status, run = _call(f"{base}/runs", token, "POST", {"env": "gridworld", "k": 100, "n": 2})
        assert status == 201, run
        assert {_call(f"{base}/runs/{run['id']}", token)[1]["id"] for _ in range(20)} == {run["id"]}
        # ... and refuses it at once when it is rotated, whichever process answers
        new = subprocess.run(cli + ["user", "token", "alice"], env=env, cwd=tmp_path, capture_output=True,
                             text=True, timeout=60, check=True).stdout.strip()
        assert {_call(f"{base}/runs", token)[0] for _ in range(30)} == {401}
        assert {_call(f"{base}/runs", new)[0] for _ in range(30)} == {200}
        # an event stream on one connection sees a stop sent over others
        req = urllib.request.Request(f"{base}/runs/{run['id']}/events?timeout=60",
                                     headers={"Authorization": f"Bearer {new}"})
        with urllib.request.urlopen(req, timeout=60) as stream:
            first = stream.readline()
            assert first.startswith(b"event:"), first
            assert _call(f"{base}/runs/{run['id']}/stop", new, "POST")[0] == 200
            t0, seen = time.time(), b""
            while b'"stopped"' not in seen and time.time() - t0 < 30:
                line = stream.readline()
                if not line:
                    break
                seen += line
        assert b'"status": "stopped"' in seen
        assert {_call(f"{base}/runs/{run['id']}", new)[1]["status"] for _ in range(20)} == {"stopped"}
    finally:
        server.terminate()
        try:
            server.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.communicate()
