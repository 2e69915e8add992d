"""Engine and session factory: SQLite (WAL, foreign keys, busy timeout) or PostgreSQL by URL."""
from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker


def _sqlite_path(url: str) -> Path | None:
    for prefix in ("sqlite:///", "sqlite+pysqlite:///"):
        if url.startswith(prefix):
            rest = url.removeprefix(prefix).split("?", 1)[0]
            return None if rest in ("", ":memory:") else Path(rest)
    return None


class _LockedSQLiteConnection(sqlite3.Connection):
    """A sqlite3 connection that releases its engine's in-process writer lock after COMMIT/ROLLBACK.

    SQLite allows one writer; threads of one process that race for it would sleep in SQLite's busy
    handler (1, 2, 5 ... 100 ms steps). Queuing them on a Python lock instead wakes the next writer
    as soon as the previous one commits. Other processes still meet the busy timeout.
    """

    writer_lock: Any = None  # threading.Lock shared by the engine's connections
    holds_lock: bool = False

    def _release(self) -> None:
        if self.holds_lock and self.writer_lock is not None:
            self.holds_lock = False
            self.writer_lock.release()

    def commit(self) -> None:
        try:
            super().commit()
        finally:
            self._release()

    def rollback(self) -> None:
        try:
            super().rollback()
        finally:
            self._release()

    def close(self) -> None:
        try:
            super().close()
        finally:
            self._release()


def make_engine(url: str, **kwargs: Any) -> Engine:
    """Create an engine for ``url``.

    SQLite: creates the parent directory, turns on WAL, ``foreign_keys`` and a 30 s busy timeout on
    every connection (several processes share the file). PostgreSQL: ``pool_pre_ping``.
    """
    if url.startswith("sqlite"):
        path = _sqlite_path(url)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
        # A plain Lock (not RLock): a session may be closed in another thread than it began in.
        writer_lock = threading.Lock()
        factory = type("LockedSQLiteConnection", (_LockedSQLiteConnection,), {"writer_lock": writer_lock})
        connect_args = {"check_same_thread": False, "timeout": 30, "factory": factory}
        connect_args.update(kwargs.pop("connect_args", {}))
        engine = create_engine(url, connect_args=connect_args, **kwargs)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
            # Let SQLAlchemy emit BEGIN itself so that BEGIN IMMEDIATE/transactions behave.
            dbapi_conn.isolation_level = None
            cur = dbapi_conn.cursor()
            if path is not None:
                cur.execute("PRAGMA journal_mode=WAL")
                cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn: Any) -> None:
            # IMMEDIATE: take the write lock at BEGIN, so concurrent writers wait (busy_timeout)
            # instead of failing with "database is locked" when a read upgrades to a write.
            # Read-only sessions (``make_session_factory(engine, readonly=True)``) use a plain BEGIN
            # so that concurrent readers never wait for each other.
            readonly = conn.get_execution_options().get("iters_readonly", False)
            if readonly:
                conn.exec_driver_sql("BEGIN")
                return
            dbapi = conn.connection.dbapi_connection
            if isinstance(dbapi, _LockedSQLiteConnection) and not dbapi.holds_lock:
                # Bounded wait: should a thread ever nest two write sessions, fall back to SQLite's
                # own busy timeout instead of deadlocking.
                dbapi.holds_lock = writer_lock.acquire(timeout=30)
            try:
                conn.exec_driver_sql("BEGIN IMMEDIATE")
            except BaseException:
                if isinstance(dbapi, _LockedSQLiteConnection):
                    dbapi._release()
                raise

        return engine
    kwargs.setdefault("pool_pre_ping", True)
    kwargs.setdefault("pool_size", 10)
    kwargs.setdefault("max_overflow", 20)
    return create_engine(url, **kwargs)


def make_session_factory(engine: Engine, readonly: bool = False) -> sessionmaker[Session]:
    """Sessions that keep loaded attributes after commit (handy for returning API responses).

    On SQLite a normal session starts with ``BEGIN IMMEDIATE`` (writers queue on the busy timeout
    instead of failing when a read upgrades to a write); ``readonly=True`` sessions use ``BEGIN``. On
    PostgreSQL ``readonly=True`` sessions run each statement in a transaction of its own (autocommit): under
    its READ COMMITTED isolation a transaction's statements see different snapshots anyway, and a read
    saves the BEGIN and ROLLBACK round trips.
    """
    if not readonly:
        return sessionmaker(bind=engine, expire_on_commit=False)
    options: dict[str, Any] = {"iters_readonly": True}
    if engine.dialect.name == "postgresql":
        options["isolation_level"] = "AUTOCOMMIT"
    bind = engine.execution_options(**options)
    return sessionmaker(bind=bind, expire_on_commit=False)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session that commits on success and rolls back on error."""
    session = factory()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def dispose(engine: Engine) -> None:
    """Drop pooled connections inherited over ``fork`` (call in each Celery child process).

    ``close=False`` leaves the parent's connections open for the parent.
    """
    engine.dispose(close=False)
