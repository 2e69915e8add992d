"""The compose deployment refuses to start without its secrets; the local defaults need none."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from iters.settings import Settings

GOOD = {
    "ITERS_DEPLOYMENT": "compose",
    "ITERS_SECRET_KEY": "k" * 32,
    "ITERS_DATABASE_URL": "postgresql+psycopg://iters:pw@postgres:5432/iters",
    "ITERS_BROKER_URL": "redis://redis:6379/0",
}


@pytest.fixture
def env(monkeypatch: pytest.MonkeyPatch):
    for key in list(os.environ):
        if key.startswith("ITERS_"):
            monkeypatch.delenv(key)

    def set_env(values: dict[str, str]) -> None:
        for key, value in values.items():
            monkeypatch.setenv(key, value)

    return set_env


def test_local_defaults_need_no_secrets(env) -> None:
    s = Settings()
    assert s.deployment == "local"
    assert s.database_url.startswith("sqlite:///") and s.broker_url.startswith("sqla+sqlite:///")
    assert s.host == "127.0.0.1" and not s.auth_required


def test_compose_with_all_secrets_starts_and_requires_auth(env) -> None:
    env(GOOD)
    s = Settings()
    assert s.deployment == "compose" and s.auth_required


@pytest.mark.parametrize(
    "drop, expected",
    [
        ("ITERS_SECRET_KEY", "ITERS_SECRET_KEY"),
        ("ITERS_DATABASE_URL", "ITERS_DATABASE_URL"),
        ("ITERS_BROKER_URL", "ITERS_BROKER_URL"),
    ],
)
def test_compose_refuses_a_missing_setting(env, drop: str, expected: str) -> None:
    env({k: v for k, v in GOOD.items() if k != drop})
    with pytest.raises(ValueError, match=expected):
        Settings()


def test_compose_refuses_a_short_secret(env) -> None:
    env({**GOOD, "ITERS_SECRET_KEY": "short"})
    with pytest.raises(ValueError, match="at least 16"):
        Settings()


def test_compose_refuses_everything_missing_and_names_it_all(env) -> None:
    env({"ITERS_DEPLOYMENT": "compose"})
    with pytest.raises(ValueError) as info:
        Settings()
    for name in ("ITERS_SECRET_KEY", "ITERS_DATABASE_URL", "ITERS_BROKER_URL"):
        assert name in str(info.value)


def test_open_bind_without_auth_is_refused(env) -> None:
    env({"ITERS_HOST": "0.0.0.0"})
    with pytest.raises(ValueError, match="127.0.0.1"):
        Settings()


def test_iters_serve_refuses_to_start_without_secrets(tmp_path) -> None:
    """The real entry point of the API container exits non-zero, before binding, with the reason."""
    clean = {k: v for k, v in os.environ.items() if not k.startswith("ITERS_")}
    clean.update(ITERS_DEPLOYMENT="compose", ITERS_HOST="0.0.0.0")
    proc = subprocess.run([sys.executable, "-m", "iters.cli", "serve", "--no-migrate"], env=clean,
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert "ITERS_SECRET_KEY" in proc.stderr and "refusing to start" in proc.stderr
