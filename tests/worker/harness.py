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


# Shortened recovery timings of the tests (the product's defaults: iters_worker.config, iters.settings).
TEST_TIMINGS = {
    "ITERS_HEARTBEAT_S": "0.5",
    "ITERS_STALE_AFTER_S": "4",
    "ITERS_REQUEUE_AFTER_S": "10",
    "ITERS_RECOVERY_INTERVAL_S": "2",
    "ITERS_PROGRESS_INTERVAL_S": "0.2",
}


def worker_env(db_url: str, broker_url: str, artifacts: Path, test_timings: bool = True,
               **extra: Any) -> dict[str, str]:
    """A worker's environment: the store, the broker, the artifacts, :data:`TEST_TIMINGS` (unless
    ``test_timings`` is false: the product's defaults, whatever this process's environment sets) and
    ``extra``; ``tests/worker`` is importable (``fakes:FakeSteps``)."""
    env = dict(os.environ)
    for key in TEST_TIMINGS:
        env.pop(key, None)
    env.update({
        "ITERS_DATABASE_URL": db_url,
        "ITERS_BROKER_URL": broker_url,
        "ITERS_ARTIFACTS_DIR": str(artifacts),
        **(TEST_TIMINGS if test_timings else {}),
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

    def pool_children(self) -> list[int]:
        """The pids of the worker's pool processes (``--pool=prefork``; none with ``solo``)."""
        out = subprocess.run(["ps", "--ppid", str(self.proc.pid), "-o", "pid="], capture_output=True,
                             text=True).stdout
        return [int(p) for p in out.split()]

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


def fake_calls(path: Path) -> list[tuple[str, int]]:
    """The (phase, iteration) pairs the fake core's call log (FAKE_CALL_LOG) holds, in order."""
    if not path.exists():
        return []
    return [(w, int(i)) for w, i, _ in (line.split() for line in path.read_text().splitlines())]


def progressed_since(factory: Any, run_id: int, index: int, since: Any) -> bool:
    """Whether iteration ``index`` of the run reported training progress at or after ``since`` (an aware
    datetime; the worker's activity record) or is past training (not failed); False while the store is
    unreachable."""
    from datetime import datetime

    from iters.store import iterations as its

    try:
        with factory() as s:
            it = its.get_iteration(s, run_id, index)
    except Exception:
        return False
    if it is None or it.status == "failed":
        return False
    if it.status != "training":
        return True
    act = (it.timings or {}).get("activity") or {}
    return act.get("phase") == "training" and bool(act.get("at")) and datetime.fromisoformat(act["at"]) >= since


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


PG_BIN = Path(os.environ.get("ITERS_TEST_PG_BIN", "/usr/lib/postgresql/15/bin"))


def _unavailable(reason: str) -> None:
    """Skip the test (under pytest), else raise: a bench cannot run without the server."""
    if "pytest" in sys.modules:
        import pytest

        pytest.skip(reason)
    raise RuntimeError(reason)


class PostgresServer:
    """A private PostgreSQL cluster (``initdb`` in a temporary directory, trust auth, a free loopback port
    and a socket in that directory) with one migrated database, ``url``; a test may stop it and start it
    again on the same port to take the store away from the API and the workers. As root, the server's
    programs run as the ``postgres`` user (PostgreSQL refuses root)."""

    def __init__(self, log_dir: Path, dbname: str = "iters") -> None:
        import pwd
        import shutil
        import socket
        import tempfile

        for prog in ("initdb", "pg_ctl", "postgres"):
            if not (PG_BIN / prog).is_file():
                _unavailable(f"PostgreSQL's {prog} is not in {PG_BIN} (set ITERS_TEST_PG_BIN)")
        self._as: list[str] = []
        self.dir = Path(tempfile.mkdtemp(prefix="iters-pg-"))
        if os.geteuid() == 0:
            try:
                user = pwd.getpwnam("postgres")
            except KeyError:
                shutil.rmtree(self.dir)
                _unavailable("running as root without a postgres user to run PostgreSQL as")
            runuser = shutil.which("runuser")
            if runuser is None:
                shutil.rmtree(self.dir)
                _unavailable("running as root without runuser to run PostgreSQL as postgres")
            os.chown(self.dir, user.pw_uid, user.pw_gid)
            self._as = [runuser, "-u", "postgres", "--"]
        self.data = self.dir / "data"
        self.log_path = log_dir / f"postgres-{self.dir.name}.log"
        self._server_log = self.dir / "server.log"  # written by the server's user; copied on close
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            self.port = sock.getsockname()[1]
        self.url = f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/{dbname}"
        self._pg("initdb", "-D", str(self.data), "-A", "trust", "-U", "postgres", "-E", "UTF8", "--no-sync",
                 "--no-instructions")
        self.start()
        self.create_database(dbname)

    def _pg(self, prog: str, *args: str, timeout: float = 120) -> None:
        p = subprocess.run([*self._as, str(PG_BIN / prog), *args], capture_output=True, text=True,
                           timeout=timeout, cwd=self.dir)
        if p.returncode != 0:
            raise RuntimeError(f"{prog} {' '.join(args)} exited with {p.returncode}:\n{p.stdout}\n{p.stderr}")

    def start(self) -> None:
        """Start the server (waits until it accepts connections)."""
        options = (f"-p {self.port} -k {self.dir} -c listen_addresses=127.0.0.1 -c fsync=off "
                   "-c max_connections=200")
        self._pg("pg_ctl", "-D", str(self.data), "-l", str(self._server_log), "-o", options, "-w", "-t", "60",
                 "start")

    def stop(self, mode: str = "immediate") -> None:
        """Stop the server: ``immediate`` (default) ends every connection at once without a checkpoint,
        as a crash would; ``fast`` shuts down cleanly."""
        self._pg("pg_ctl", "-D", str(self.data), "-m", mode, "-w", "-t", "60", "stop")

    def running(self) -> bool:
        return subprocess.run([*self._as, str(PG_BIN / "pg_ctl"), "-D", str(self.data), "status"],
                              capture_output=True).returncode == 0

    def create_database(self, name: str) -> str:
        """Create database ``name`` and run the store's migrations on it; its URL."""
        from sqlalchemy import create_engine, text

        from iters.store.migrate import upgrade_db

        admin = create_engine(self.url.rsplit("/", 1)[0] + "/postgres", isolation_level="AUTOCOMMIT")
        try:
            with admin.connect() as c:
                c.execute(text(f'CREATE DATABASE "{name}"'))
        finally:
            admin.dispose()
        url = self.url.rsplit("/", 1)[0] + f"/{name}"
        upgrade_db(url)
        return url

    def close(self) -> None:
        """Stop the server if it runs and remove its directory (its log is kept in ``log_path``)."""
        import shutil

        try:
            if self.data.exists() and self.running():
                self.stop("fast")
        finally:
            if self._server_log.exists():
                shutil.copyfile(self._server_log, self.log_path)
            shutil.rmtree(self.dir, ignore_errors=True)
