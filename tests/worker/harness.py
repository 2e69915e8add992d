"""Real worker processes (and the API) as subprocesses for the integration tests."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent


def worker_env(db_url: str, broker_url: str, artifacts: Path, **extra: Any) -> dict[str, str]:
    env = dict(os.environ)
    env.update({
        "ITERS_DATABASE_URL": db_url,
        "ITERS_BROKER_URL": broker_url,
        "ITERS_ARTIFACTS_DIR": str(artifacts),
        "ITERS_HEARTBEAT_S": "0.5",
        "ITERS_STALE_AFTER_S": "4",
        "ITERS_REQUEUE_AFTER_S": "10",
        "ITERS_RECOVERY_INTERVAL_S": "2",
        "ITERS_PROGRESS_INTERVAL_S": "0.2",
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": os.pathsep.join([str(ROOT / "tests" / "worker"), env.get("PYTHONPATH", "")]),
    })
    env.update({k: str(v) for k, v in extra.items()})
    return env


class Worker:
    """``celery -A iters_worker.app worker`` in its own process group, logging to a file."""

    def __init__(self, env: dict[str, str], name: str, log_dir: Path, pool: str = "solo") -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "ab")
        cmd = [str(VENV_BIN / "celery"), "-A", "iters_worker.app", "worker", f"--pool={pool}",
               "--concurrency=1", "-Q", "training", f"--hostname={name}@%h", "--loglevel=INFO",
               "--without-gossip", "--without-mingle", "--without-heartbeat"]
        self.proc = subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def kill(self) -> None:
        """SIGKILL the whole process group (the worker and any pool child): no cleanup at all."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.kill()
        self._log.close()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def wait_until(pred: Callable[[], Any], timeout: float, what: str, poll: float = 0.2,
               workers: list[Worker] | None = None) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        for w in workers or []:
            if w.proc.poll() is not None:
                raise AssertionError(f"worker {w.name} exited ({w.proc.returncode}):\n{w.log()[-4000:]}")
        time.sleep(poll)
    logs = "\n".join(f"--- {w.name}\n{w.log()[-3000:]}" for w in workers or [])
    raise AssertionError(f"timed out after {timeout}s waiting for {what}\n{logs}")


class ApiServer:
    """The real FastAPI app served by uvicorn in a thread on a free loopback port."""

    def __init__(self, db_url: str, broker_url: str, artifacts: Path) -> None:
        import socket
        import threading

        import uvicorn

        from iters.api.app import create_app
        from iters.settings import Settings

        settings = Settings(database_url=db_url, broker_url=broker_url, artifacts_dir=artifacts)
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            self.port = sock.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=self.port, log_level="warning")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


def flush_redis_db(url: str) -> None:
    """Empty only the test's own Redis database (e.g. redis://127.0.0.1:6379/5)."""
    import redis

    redis.Redis.from_url(url).flushdb()


class RedisServer:
    """A private ``redis-server`` on a free loopback port (no persistence) that a test may stop and
    start again on the same port, to take the broker away from a worker."""

    def __init__(self, log_dir: Path) -> None:
        import shutil
        import socket

        self.binary = shutil.which("redis-server")
        if self.binary is None:
            import pytest

            pytest.skip("redis-server is not installed")
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            self.port = sock.getsockname()[1]
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.log_path = log_dir / f"redis-{self.port}.log"
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        import redis

        self.proc = subprocess.Popen([self.binary, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "",
                                      "--appendonly", "no", "--logfile", str(self.log_path)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
        client = redis.Redis.from_url(self.url, socket_connect_timeout=0.5)
        wait_until(lambda: self._ping(client), 10, f"redis-server on port {self.port}", poll=0.05)

    @staticmethod
    def _ping(client: Any) -> bool:
        try:
            return bool(client.ping())
        except Exception:
            return False

    def stop(self) -> None:
        """SIGKILL the server (queued messages are lost, as with a crash without persistence)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self.proc = None
