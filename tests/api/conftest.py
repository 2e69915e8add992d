"""Fixtures for API tests: a migrated database (SQLite file, or a fresh PostgreSQL database), the real
app with a recording queue (see ``api_support``)."""
from __future__ import annotations

import uuid
from collections.abc import Iterator
from typing import Any

import pytest
from api_support import PG_ADMIN_URL, World, _pg_available
from sqlalchemy import create_engine, text

from iters.store.migrate import upgrade_db


@pytest.fixture(scope="session")
def pg_server() -> bool:
    return _pg_available()


@pytest.fixture
def sqlite_url(tmp_path: Any) -> str:
    return f"sqlite:///{tmp_path / 'api.db'}"


@pytest.fixture
def pg_url(pg_server: bool) -> Iterator[str]:
    """A fresh PostgreSQL database with a unique name, dropped afterwards."""
    if not pg_server:
        pytest.skip("PostgreSQL at 127.0.0.1:5432 is not reachable")
    name = f"iters_api_test_{uuid.uuid4().hex[:10]}"
    admin = create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = PG_ADMIN_URL.rsplit("/", 1)[0] + f"/{name}"
    try:
        yield url
    finally:
        with admin.connect() as c:
            c.execute(text(
                f"SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{name}' "
                "AND pid <> pg_backend_pid()"))
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def db_url(request: pytest.FixtureRequest) -> str:
    """Every test using this runs on SQLite and on the real PostgreSQL server."""
    url = request.getfixturevalue("sqlite_url" if request.param == "sqlite" else "pg_url")
    upgrade_db(url)
    return url


@pytest.fixture
def world(db_url: str) -> Iterator[World]:
    w = World(db_url)
    yield w
    w.close()


@pytest.fixture
def auth_world(db_url: str) -> Iterator[World]:
    w = World(db_url, auth_required=True)
    yield w
    w.close()


@pytest.fixture
def sqlite_world(sqlite_url: str) -> Iterator[World]:
    upgrade_db(sqlite_url)
    w = World(sqlite_url)
    yield w
    w.close()


@pytest.fixture
def art_world(sqlite_url: str, tmp_path: Any) -> Iterator[World]:
    """Token mode with the run files under ``tmp_path/artifacts`` (the artifact and export routes read them)."""
    upgrade_db(sqlite_url)
    w = World(sqlite_url, auth_required=True, artifacts_dir=str(tmp_path / "artifacts"))
    yield w
    w.close()
