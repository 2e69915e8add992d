"""The API image installs the backend without its `train` extra. Serve the real API (``iters serve``) in a
process where torch, stable-baselines3, highway-env, matplotlib and pandas cannot be imported, and use it:
list the environments, validate a rule, start a run (enqueued on an embedded broker, no worker needed)."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

BLOCKED = ("torch", "stable_baselines3", "highway_env", "matplotlib", "pandas")
LAUNCH = f"""
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {BLOCKED!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}} (not in the API image)", name=name)
sys.meta_path.insert(0, Block())
from iters.cli import main
sys.exit(main(sys.argv[1:]))
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def request(url: str, body: dict | None = None) -> tuple[int, object]:
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.load(r)
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


def test_api_serves_without_the_train_extra(tmp_path: Path) -> None:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ITERS_")}
    env.update(ITERS_DATABASE_URL=f"sqlite:///{tmp_path / 'iters.db'}",
               ITERS_BROKER_URL=f"sqla+sqlite:///{tmp_path / 'broker.db'}",
               ITERS_ARTIFACTS_DIR=str(tmp_path / "artifacts"))
    proc = subprocess.Popen([sys.executable, "-c", LAUNCH, "serve", "--port", str(port), "--no-ui"],
                            env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{port}/api/v1"
    try:
        deadline = time.time() + 90
        status = None
        while time.time() < deadline and proc.poll() is None:
            try:
                status, envs = request(f"{base}/envs")
                break
            except OSError:
                time.sleep(0.3)
        assert status == 200, proc.stdout.read() if proc.poll() is not None else "no answer"
        names = {e["name"] for e in envs}
        assert {"gridworld", "inventory", "highway"} <= names
        status, body = request(f"{base}/rules/validate", {"env": "inventory", "rule": "COUNT(action > 0) > 5"})
        assert status == 200 and body["valid"] is True, body
        status, body = request(f"{base}/runs", {"env": "gridworld", "k": 100, "n": 1, "p": 10})
        assert status in (200, 201), body
        status, body = request(f"{base}/runs/{body['id']}")
        assert status == 200 and body["env"] == "gridworld", body
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    assert "Traceback" not in out, out


def test_cold_start_concurrent_first_requests(tmp_path: Path) -> None:
    """The browser loads several things at once right after `make run`: no first request may fail
    (regression: the task registry built specs lazily without a lock -> 500 'unknown task')."""
    from concurrent.futures import ThreadPoolExecutor

    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ITERS_")}
    env.update(ITERS_DATABASE_URL=f"sqlite:///{tmp_path / 'iters.db'}",
               ITERS_BROKER_URL=f"sqla+sqlite:///{tmp_path / 'broker.db'}",
               ITERS_ARTIFACTS_DIR=str(tmp_path / "artifacts"))
    proc = subprocess.Popen([sys.executable, "-m", "iters.cli", "serve", "--port", str(port), "--no-ui"],
                            env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 90
        while time.time() < deadline and proc.poll() is None:
            try:  # wait for the socket only: no request may warm the registry before the burst
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.1)
        with ThreadPoolExecutor(8) as ex:
            results = list(ex.map(lambda _: request(f"http://127.0.0.1:{port}/api/v1/envs")[0], range(8)))
        assert results == [200] * 8
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
