"""scripts/run_local.py, the supervisor behind `make run` and the e2e stage: it migrates, serves, waits
until `GET /api/v1/envs` answers, propagates a command's exit code, and stops its children on SIGINT."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "run_local.py"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env_with_stub() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ITERS_")}
    env["ITERS_APP_FACTORY"] = "stub_app:create_app"
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent), env.get("PYTHONPATH", "")])
    return env


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purposes
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("code", [0, 3])
def test_command_exit_code_propagates(code: int, tmp_path: Path) -> None:
    port = free_port()
    check = ("import os, sys, urllib.request, json; "
             "r = json.load(urllib.request.urlopen(os.environ['ITERS_E2E_URL'] + '/api/v1/envs')); "
             f"sys.exit({code} if r == [{{'name': 'stub'}}] else 99)")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--var-dir", str(tmp_path), "--port", str(port),
                           "--no-worker", "--", sys.executable, "-c", check],
                          env=env_with_stub(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == code, proc.stdout + proc.stderr
    assert (tmp_path / "iters.db").is_file()  # migrated before serving
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=1).close()  # and stopped after


def test_sigint_stops_everything(tmp_path: Path) -> None:
    port = free_port()
    proc = subprocess.Popen([sys.executable, str(SCRIPT), "--temp", "--port", str(port), "--no-worker"],
                            env=env_with_stub(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    deadline = time.time() + 90
    while time.time() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if "is up:" in line or proc.poll() is not None:
            break
    assert any(f"http://127.0.0.1:{port}/" in l for l in lines), "".join(lines)
    children = [int(p) for p in subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                                               text=True).stdout.split()]
    assert children
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, "".join(lines) + out
    assert "stopped" in out
    time.sleep(0.5)
    assert not [pid for pid in children if alive(pid)]


def test_api_that_cannot_start_fails_fast(tmp_path: Path) -> None:
    env = env_with_stub()
    env["ITERS_APP_FACTORY"] = "stub_app:no_such_factory"
    t0 = time.time()
    proc = subprocess.run([sys.executable, str(SCRIPT), "--var-dir", str(tmp_path), "--port", str(free_port()),
                           "--no-worker", "--ready-timeout", "60"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert time.time() - t0 < 50
    assert "did not come up" in proc.stdout


def test_port_in_use_is_refused() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run([sys.executable, str(SCRIPT), "--temp", "--port", str(port), "--no-worker"],
                              env=env_with_stub(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "already in use" in proc.stdout


def test_a_worker_that_dies_is_restarted(tmp_path: Path) -> None:
    """SIGKILL the worker: the supervisor logs it and starts a new one within seconds; Ctrl-C still
    stops everything."""
    import queue
    import re
    import threading

    port = free_port()
    proc = subprocess.Popen([sys.executable, str(SCRIPT), "--var-dir", str(tmp_path), "--port", str(port)],
                            env=env_with_stub(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: "queue.Queue[str]" = queue.Queue()
    seen: list[str] = []
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()

    def wait_for(pattern: str, timeout: float) -> re.Match:
        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                line = lines.get(timeout=0.2)
            except queue.Empty:
                continue
            seen.append(line)
            if m := re.search(pattern, line):
                return m
        raise AssertionError(f"no line matching {pattern!r} within {timeout}s:\n{''.join(seen[-60:])}")

    try:
        first = int(wait_for(r"starting worker \(pid (\d+)\)", 90).group(1))
        wait_for(r"is up:", 90)
        time.sleep(1.0)
        os.kill(first, signal.SIGKILL)
        t0 = time.time()
        wait_for(r"worker \(pid %d\) exited with code -9" % first, 10)
        wait_for(r"restarting worker \(restart 1\)", 10)
        second = int(wait_for(r"starting worker \(pid (\d+)\)", 5).group(1))
        assert second != first and alive(second) and time.time() - t0 < 10
        wait_for(r"celery@\S+ ready|iters worker ready", 60)  # the new worker serves the queue
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    assert proc.returncode == 0, "".join(seen[-60:])
    time.sleep(0.5)
    assert not alive(second)
