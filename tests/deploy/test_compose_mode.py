"""The API as the compose deployment runs it (ITERS_DEPLOYMENT=compose, PostgreSQL, Redis broker, a secret
key, bound to 0.0.0.0), against the real servers of this machine: `iters serve` migrates and serves,
tokens are required, and `iters user create` gives a token that works."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid

import pytest

pytestmark = [pytest.mark.postgres, pytest.mark.redis]
ADMIN_URL = os.environ.get("ITERS_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")
REDIS_URL = os.environ.get("ITERS_TEST_REDIS_URL", "redis://127.0.0.1:6379/7")


def reachable(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
        return True
    except OSError:
        return False


@pytest.fixture
def database_url():
    if not reachable(5432):
        pytest.skip("PostgreSQL is not running on 127.0.0.1:5432 (scripts/ensure-services.sh starts it)")
    import psycopg

    name = f"iters_deploy_{uuid.uuid4().hex[:8]}"
    dsn = ADMIN_URL.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    yield ADMIN_URL.rsplit("/", 1)[0] + "/" + name
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def get(url: str, token: str | None = None) -> int:
    req = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"} if token else {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            json.load(r)
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def test_compose_mode_serves_with_tokens(database_url: str, tmp_path) -> None:
    if not reachable(6379):
        pytest.skip("Redis is not running on 127.0.0.1:6379 (scripts/ensure-services.sh starts it)")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("ITERS_")}
    env.update(ITERS_DEPLOYMENT="compose", ITERS_SECRET_KEY="compose-test-secret-0123456789",
               ITERS_DATABASE_URL=database_url, ITERS_BROKER_URL=REDIS_URL, ITERS_HOST="0.0.0.0",
               ITERS_PORT=str(port), ITERS_ARTIFACTS_DIR=str(tmp_path / "artifacts"))
    cli = [sys.executable, "-m", "iters.cli"]
    server = subprocess.Popen(cli + ["serve", "--no-ui"], env=env, cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        base = f"http://127.0.0.1:{port}/api/v1"
        deadline = time.time() + 90
        while time.time() < deadline and server.poll() is None and not reachable(port):
            time.sleep(0.2)
        assert server.poll() is None, server.stdout.read()
        assert get(f"{base}/runs") == 401  # tokens are required in the compose deployment
        made = subprocess.run(cli + ["user", "create", "alice"], env=env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=60)
        assert made.returncode == 0, made.stderr
        token = made.stdout.strip()
        assert get(f"{base}/runs", token) == 200
        assert get(f"{base}/runs", token + "x") == 401
        again = subprocess.run(cli + ["user", "create", "alice"], env=env, cwd=tmp_path,
                               capture_output=True, text=True, timeout=60)
        assert again.returncode == 1 and "exists" in again.stderr
        rotated = subprocess.run(cli + ["user", "token", "alice"], env=env, cwd=tmp_path,
                                 capture_output=True, text=True, timeout=60)
        new = rotated.stdout.strip()
        assert rotated.returncode == 0 and new != token
        assert get(f"{base}/runs", new) == 200
    finally:
        server.terminate()
        server.communicate(timeout=30)
