"""The docker-compose deployment: the file is valid (``docker-compose config``), has every service with its
health check, scales workers, keeps the API image free of torch, and refuses to render without its secrets.

No Docker engine is needed: ``docker-compose config`` only parses and interpolates. ``make test`` installs
Debian's docker-compose when it is missing; without the binary these tests skip and say why.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
SECRETS = {"POSTGRES_PASSWORD": "pg-test-password-123", "ITERS_SECRET_KEY": "s" * 32}

yaml = pytest.importorskip("yaml")
needs_compose = pytest.mark.skipif(
    shutil.which("docker-compose") is None,
    reason="the docker-compose binary is absent (make test installs it: apt-get install -y docker-compose)",
)


def compose_config(extra_env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    # A clean environment and no .env file, so a developer's .env cannot hide a missing secret.
    env = {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "LANG", "LC_ALL")}
    env.update(extra_env)
    empty = Path(tempfile.gettempdir()) / "iters-empty.env"
    empty.write_text("")
    return subprocess.run(
        ["docker-compose", "--env-file", str(empty), "--project-directory", str(ROOT),
         "-f", str(COMPOSE), "config", *args],
        env=env, capture_output=True, text=True, timeout=60,
    )


@pytest.fixture(scope="module")
def config() -> dict:
    if shutil.which("docker-compose") is None:
        pytest.skip("the docker-compose binary is absent (make test installs it with apt-get)")
    proc = compose_config(SECRETS)
    assert proc.returncode == 0, proc.stderr
    return yaml.safe_load(proc.stdout)


@needs_compose
def test_compose_file_is_valid(config: dict) -> None:
    assert set(config["services"]) == {"postgres", "redis", "api", "worker", "ui"}
    for name, svc in config["services"].items():
        assert "healthcheck" in svc, f"{name} has no health check"
    assert {"pgdata", "artifacts"} <= set(config["volumes"])


@needs_compose
def test_compose_services_are_wired(config: dict) -> None:
    s = config["services"]
    api_env, worker_env = s["api"]["environment"], s["worker"]["environment"]
    for env in (api_env, worker_env):
        assert env["ITERS_DEPLOYMENT"] == "compose"
        assert env["ITERS_DATABASE_URL"].startswith("postgresql+psycopg://")
        assert "@postgres:5432/" in env["ITERS_DATABASE_URL"]
        assert env["ITERS_BROKER_URL"].startswith("redis://redis:6379")
        assert env["ITERS_SECRET_KEY"] == SECRETS["ITERS_SECRET_KEY"]
    # API and workers share one artifact volume.
    mounts = lambda svc: {v["source"] if isinstance(v, dict) else v.split(":")[0] for v in svc["volumes"]}
    assert "artifacts" in mounts(s["api"]) and "artifacts" in mounts(s["worker"])
    assert "pgdata" in mounts(s["postgres"])
    assert s["api"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert s["worker"]["depends_on"]["api"]["condition"] == "service_healthy"
    assert s["ui"]["depends_on"]["api"]["condition"] == "service_healthy"
    assert s["api"]["build"]["dockerfile"] == "docker/api.Dockerfile"
    assert s["worker"]["build"]["dockerfile"] == "docker/worker.Dockerfile"
    assert s["ui"]["build"]["dockerfile"] == "docker/ui.Dockerfile"


@needs_compose
def test_worker_can_scale(config: dict) -> None:
    worker = config["services"]["worker"]
    # --scale worker=N needs no fixed container name and no published host port.
    assert "container_name" not in worker and "ports" not in worker
    assert "--concurrency=1" in worker["command"]
    assert compose_config(SECRETS, "--services").returncode == 0


@needs_compose
@pytest.mark.parametrize("missing", sorted(SECRETS))
def test_compose_refuses_without_secrets(missing: str) -> None:
    env = {k: v for k, v in SECRETS.items() if k != missing}
    proc = compose_config(env)
    assert proc.returncode != 0
    assert missing in proc.stderr


@needs_compose
def test_compose_environment_is_accepted_by_settings(config: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """What compose hands the API is exactly what iters.settings needs in the compose deployment."""
    from iters.settings import Settings

    for key in list(os.environ):
        if key.startswith("ITERS_"):
            monkeypatch.delenv(key)
    for key, value in config["services"]["api"]["environment"].items():
        monkeypatch.setenv(key, str(value))
    s = Settings()
    assert s.deployment == "compose" and s.auth_required and s.host == "0.0.0.0"
    monkeypatch.delenv("ITERS_SECRET_KEY")
    with pytest.raises(ValueError, match="ITERS_SECRET_KEY"):
        Settings()


def test_api_image_has_no_torch() -> None:
    text = (ROOT / "docker" / "api.Dockerfile").read_text()
    assert "torch" not in re.sub(r"#.*", "", text)
    assert "[train" not in text and "optional-dependencies" not in text
    worker = (ROOT / "docker" / "worker.Dockerfile").read_text()
    assert "download.pytorch.org/whl/cpu" in worker


def test_nginx_proxies_api_to_the_api_service() -> None:
    conf = (ROOT / "docker" / "nginx.conf").read_text()
    assert re.search(r"server\s+api:8000", conf)
    assert re.search(r"location\s+/api/\s*\{[^}]*proxy_pass\s+http://iters_api", conf)
    assert "proxy_buffering off" in conf  # server-sent events
    assert "try_files $uri $uri/ /index.html" in conf


def test_env_example_sets_every_required_secret() -> None:
    example = (ROOT / ".env.example").read_text()
    required = set(re.findall(r"\$\{(\w+):\?", COMPOSE.read_text()))
    assert required == set(SECRETS)
    for name in required:
        assert re.search(rf"^{name}=\S+", example, re.M), name


@needs_compose
def test_env_example_renders_the_deployment() -> None:
    """`cp .env.example .env && docker-compose up` is what the README says: that .env must be complete."""
    env = {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "LANG", "LC_ALL")}
    proc = subprocess.run(["docker-compose", "--env-file", str(ROOT / ".env.example"), "--project-directory",
                           str(ROOT), "-f", str(COMPOSE), "config"], env=env, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    ui = yaml.safe_load(proc.stdout)["services"]["ui"]
    assert any("8080" in str(p) for p in ui["ports"])
