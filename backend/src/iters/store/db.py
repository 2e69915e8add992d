"""Engine and session factory: SQLite (WAL, foreign keys, one writer queue per file) or PostgreSQL by URL."""
from __future__ import annotations

import fcntl
import os
import sqlite3
import threading
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker


def sqlite_path(url: str) -> Path | None:
    """The database file of a SQLite URL (None for an in-memory database or another database)."""
    for prefix in ("sqlite:///", "sqlite+pysqlite:///"):
        if url.startswith(prefix):
            rest = url.removeprefix(prefix).split("?", 1)[0]
            return None if rest in ("", ":memory:") else Path(rest)
    return None


class WriterLock:
    """One SQLite database's writer queue: a thread lock for this process and an ``flock`` on
    ``<db>-writer.lock`` between processes (API processes, workers and their pool children).

    SQLite allows one writer. Writers that race for it sleep in SQLite's busy handler (1, 2, 5 ... 100 ms
    steps), so under load a writer can sleep for hundreds of milliseconds while others keep committing.
    Queued on these locks instead, the next writer wakes as soon as the previous one commits. The lock
    file is opened once per process (a forked child opens its own: an inherited descriptor would share
    the parent's lock). ``path=None`` (an in-memory database): the thread lock only.

    The wait for the file lock is not bounded (``flock`` has no timeout; polling it with ``LOCK_NB``
    and short sleeps gave POST marks a longer tail with 2 API processes): a writer waits as long as the transactions
    before it last, and a process that dies releases its lock with its descriptor.
    """

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.thread_lock = threading.Lock()
        self.owner: int | None = None  # the thread that holds it (for the fork guard)
        self._fd: int | None = None

    def acquire(self, timeout: float) -> bool:
        """Take the lock; False if the thread lock was not free within ``timeout`` (the caller then
        relies on SQLite's own busy timeout, e.g. a thread that nests two write sessions)."""
        if not self.thread_lock.acquire(timeout=timeout):
            return False
        self.owner = threading.get_ident()
        if self.path is not None:
            try:
                if self._fd is None:
                    self._fd = os.open(self.lock_file, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
                fcntl.flock(self._fd, fcntl.LOCK_EX)
            except OSError:  # e.g. a read-only directory: SQLite's busy timeout still orders the writers
                self._close_fd()
        return True

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            except OSError:
                self._close_fd()
        self.owner = None
        self.thread_lock.release()

    def locked(self) -> bool:
        """Whether a thread of this process holds the lock."""
        return self.thread_lock.locked()

    @property
    def lock_file(self) -> str:
        return f"{self.path}-writer.lock"

    def _close_fd(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None


_writer_locks: dict[str, WriterLock] = {}
_writer_locks_guard = threading.Lock()
_every_writer_lock: weakref.WeakSet[WriterLock] = weakref.WeakSet()


def writer_lock_for(path: Path | None) -> WriterLock:
    """The process's writer lock of a database file (one per file, shared by every engine on it)."""
    if path is None:
        lock = WriterLock(None)
        _every_writer_lock.add(lock)
        return lock
    key = str(path.resolve())
    with _writer_locks_guard:
        lock = _writer_locks.get(key)
        if lock is None:
            lock = _writer_locks[key] = WriterLock(Path(key))
            _every_writer_lock.add(lock)
        return lock


FORK_WAIT_S = 10.0
_held_for_fork: list[WriterLock] = []


def _hold_writer_locks_for_fork() -> None:
    # SQLite keeps the bookkeeping of its file locks in the process's memory: a child forked while another
    # thread is inside a write transaction inherits "this process holds the write lock" with no connection
    # left to release it, and every write the child makes fails with "database is locked"
    # (https://www.sqlite.org/howtocorrupt.html, 2.6). So a fork waits for those transactions to end: a
    # Celery worker forks a new pool child while its recovery thread may be writing.
    me = threading.get_ident()
    for lock in list(_every_writer_lock):
        if lock.owner != me and lock.thread_lock.acquire(timeout=FORK_WAIT_S):
            _held_for_fork.append(lock)


def _release_writer_locks_after_fork() -> None:
    while _held_for_fork:
        _held_for_fork.pop().thread_lock.release()


def _reset_writer_locks_in_child() -> None:
    # A forked child keeps the parent's engines but none of its threads: every lock starts free, and the
    # child opens its own lock file descriptor (closing the inherited copy leaves the parent's lock alone).
    global _writer_locks_guard
    _writer_locks_guard = threading.Lock()
    _held_for_fork.clear()
    for lock in list(_every_writer_lock):
        lock.thread_lock = threading.Lock()
        lock.owner = None
        lock._close_fd()


os.register_at_fork(before=_hold_writer_locks_for_fork, after_in_parent=_release_writer_locks_after_fork,
                    after_in_child=_reset_writer_locks_in_child)


class _LockedSQLiteConnection(sqlite3.Connection):
    """A sqlite3 connection that releases its database's :class:`WriterLock` after COMMIT/ROLLBACK."""

    writer_lock: WriterLock | None = None  # shared by the engine's connections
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
    every connection, and queues write transactions on the file's :class:`WriterLock` (several processes
    share the file). PostgreSQL: ``pool_pre_ping``.
    """
    if url.startswith("sqlite"):
        path = sqlite_path(url)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
        # A plain Lock inside (not RLock): a session may be closed in another thread than it began in.
        writer_lock = writer_lock_for(path)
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

    On SQLite a normal session starts with ``BEGIN IMMEDIATE`` after taking the file's :class:`WriterLock`
    (writers queue instead of failing when a read upgrades to a write); ``readonly=True`` sessions use ``BEGIN``. On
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
