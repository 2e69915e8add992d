"""Settings shared by the API and the worker, read from ITERS_* environment variables.

Defaults are the embedded single-machine setup used by ``make run``: SQLite, a broker that needs no
server (kombu's SQLAlchemy transport on a SQLite file) and artifacts in ``./var``. The docker-compose
deployment sets ``ITERS_DEPLOYMENT=compose``, which refuses to start without its secrets.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

VAR_DIR = Path.cwd() / "var"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="ITERS_", env_file=None, extra="ignore")

    deployment: Literal["local", "compose"] = "local"
    database_url: str = Field(default_factory=lambda: f"sqlite:///{VAR_DIR / 'iters.db'}")
    broker_url: str = Field(default_factory=lambda: f"sqla+sqlite:///{VAR_DIR / 'broker.db'}")
    result_backend: str | None = None
    artifacts_dir: Path = Field(default_factory=lambda: VAR_DIR / "artifacts")
    # Longest chunk we expect (highway, k=10000 at ~20 steps/s is ~10 min); redelivery only after this.
    visibility_timeout_s: int = 6 * 3600
    # A worker claim whose heartbeat is older than this is abandoned (the worker died): the worker
    # takes such work over, and the API lets a stopped run with only such claims be deleted or resumed.
    # Six missed heartbeats (5 s each): a dead worker's phase goes on elsewhere within about 40 s.
    stale_after_s: float = 30.0
    host: str = "127.0.0.1"
    port: int = 8000
    # API processes of `iters serve` (uvicorn workers); None: one per CPU this process may use, at most 4
    # (SQLite's writers of all processes queue on one lock file, iters.store.db.WriterLock; 1 for an
    # in-memory database; bench/results/api_load_processes.json compares 1 and 2). Every process
    # reads the same database: caches are keyed on what the database says (summary versions, updated_at),
    # tokens are confirmed per request, event streams poll the database.
    api_workers: int | None = Field(default=None, ge=1, le=64)
    # Single-user mode: no token needed (only allowed when bound to loopback).
    auth_required: bool = False
    secret_key: str | None = None
    static_dir: Path | None = None
    max_body_bytes: int = 1_000_000
    # Limits per user input: marks on one iteration (each is augmented p times at the submit) and
    # live event streams one user holds open (each polls the database).
    max_marks_per_iteration: int = 200
    # Threads per API process that write marks (add, edit, delete). Writes to one database take turns
    # anyway; queueing the rest first-come first-served keeps 50 clients from fighting for the GIL.
    mark_write_threads: int = Field(default=2, ge=1, le=64)
    max_event_streams_per_user: int = 4
    cors_origins: list[str] = []
    # FastAPI's native OpenTelemetry spans/metrics/logs (off by default: they cost CPU per request).
    telemetry: bool = False

    @model_validator(mode="after")
    def _check_deployment(self) -> "Settings":
        if self.deployment == "compose":
            missing = []
            if not self.secret_key or len(self.secret_key) < 16:
                missing.append("ITERS_SECRET_KEY (at least 16 characters)")
            if self.database_url.startswith("sqlite"):
                missing.append("ITERS_DATABASE_URL (a PostgreSQL URL)")
            if self.broker_url.startswith("sqla+"):
                missing.append("ITERS_BROKER_URL (a Redis URL)")
            if missing:
                raise ValueError("the compose deployment needs these settings: " + ", ".join(missing))
            self.auth_required = True
        if not self.auth_required and self.host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError("without ITERS_AUTH_REQUIRED=true the server may only bind to 127.0.0.1")
        return self


def api_processes(settings: Settings) -> int:
    """How many API processes ``iters serve`` starts: ``api_workers``, else the CPUs this process may use
    (at most 4); 1 for an in-memory SQLite database, which processes cannot share."""
    if settings.api_workers is not None:
        return settings.api_workers
    from iters.store.db import sqlite_path

    if settings.database_url.startswith("sqlite") and sqlite_path(settings.database_url) is None:
        return 1
    from iters.core.cpus import usable_cpus

    return min(4, usable_cpus())


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (cached; tests call ``get_settings.cache_clear()``)."""
    return Settings()
