"""SQLite's writers queue on one lock per database file, across the processes that share it."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import text

from iters.store.db import make_engine, make_session_factory, writer_lock_for

TRY_LOCK = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
except BlockingIOError:
    sys.exit(1)
sys.exit(0)
"""


def _lock_is_free(db: Path) -> bool:
    """Whether another process could take the database's writer lock now."""
    return subprocess.run([sys.executable, "-c", TRY_LOCK, f"{db}-writer.lock"]).returncode == 0


def test_a_write_transaction_holds_the_files_writer_lock_for_other_processes(tmp_path: Path) -> None:
    db = tmp_path / "x.db"
    engine = make_engine(f"sqlite:///{db}")
    with engine.begin() as c:
        c.execute(text("CREATE TABLE t (v INTEGER)"))
    writes, reads = make_session_factory(engine), make_session_factory(engine, readonly=True)
    with reads() as r:
        r.execute(text("SELECT count(*) FROM t")).scalar()
        assert _lock_is_free(db)  # a read takes no writer lock
    with writes() as s:
        s.execute(text("INSERT INTO t VALUES (1)"))
        assert not _lock_is_free(db)
        s.commit()
        assert _lock_is_free(db)
        s.execute(text("INSERT INTO t VALUES (2)"))
        assert not _lock_is_free(db)
        s.rollback()
    assert _lock_is_free(db)
    engine.dispose()


def test_engines_on_one_file_share_the_processes_lock(tmp_path: Path) -> None:
    db = tmp_path / "x.db"
    assert writer_lock_for(db) is writer_lock_for(tmp_path / "." / "x.db")
    assert writer_lock_for(db) is not writer_lock_for(tmp_path / "y.db")
    assert writer_lock_for(None) is not writer_lock_for(None)  # in-memory databases are not shared


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork")
def test_a_forked_child_starts_with_its_own_free_lock(tmp_path: Path) -> None:
    """The parent holds the lock when it forks: the child's lock is free, with no inherited descriptor (whose
    unlock would release the parent's lock), and the parent still holds its lock after the child used one."""
    db = tmp_path / "x.db"
    engine = make_engine(f"sqlite:///{db}")
    with engine.begin() as c:
        c.execute(text("CREATE TABLE t (v INTEGER)"))
    lock = writer_lock_for(db)
    with make_session_factory(engine)() as s:
        s.execute(text("INSERT INTO t VALUES (1)"))
        assert lock.thread_lock.locked() and lock._fd is not None
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child reports by its exit code
            ok = lock._fd is None and not lock.thread_lock.locked()
            if ok:
                lock.thread_lock.acquire()
                lock.thread_lock.release()
            os._exit(0 if ok else 1)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0
        assert not _lock_is_free(db)
        s.commit()
    assert _lock_is_free(db)
    engine.dispose()


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork")
def test_a_fork_waits_for_another_threads_write_transaction(tmp_path: Path) -> None:
    """A Celery worker forks a pool child while its recovery thread writes: the fork waits for that
    transaction to commit, so the child (whose SQLite would otherwise inherit "the write lock is held" with
    no connection to release it) can write. Without the wait the child's write fails "database is locked"."""
    import sqlite3
    import threading
    import time

    db = tmp_path / "x.db"
    engine = make_engine(f"sqlite:///{db}")
    with engine.begin() as c:
        c.execute(text("CREATE TABLE t (v INTEGER)"))
    writing, hold_s = threading.Event(), 0.5

    def write_slowly() -> None:
        with make_session_factory(engine)() as s:
            s.execute(text("INSERT INTO t VALUES (1)"))
            writing.set()
            time.sleep(hold_s)
            s.commit()

    writer = threading.Thread(target=write_slowly)
    writer.start()
    writing.wait(10)
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child reports by its exit code
        con = sqlite3.connect(db, timeout=2, isolation_level=None)
        try:
            con.execute("BEGIN IMMEDIATE")
            con.execute("INSERT INTO t VALUES (2)")
            con.execute("COMMIT")
        except sqlite3.OperationalError:
            os._exit(1)
        os._exit(0)
    waited = time.monotonic() - t0
    _, status = os.waitpid(pid, 0)
    writer.join()
    assert os.waitstatus_to_exitcode(status) == 0, "the child could not write"
    assert waited >= hold_s * 0.5
    with engine.connect() as c:
        assert sorted(v for (v,) in c.execute(text("SELECT v FROM t"))) == [1, 2]
    engine.dispose()


def test_iters_serve_starts_one_api_process_per_cpu_on_a_sqlite_file_and_one_in_memory(monkeypatch) -> None:
    from iters.settings import Settings, api_processes

    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1, 2, 3, 4, 5})
    assert api_processes(Settings(database_url="sqlite:///data/iters.db")) == 4
    assert api_processes(Settings(database_url="postgresql+psycopg://u@h/db")) == 4
    assert api_processes(Settings(database_url="sqlite://")) == 1
    assert api_processes(Settings(database_url="sqlite:///:memory:")) == 1
    assert api_processes(Settings(database_url="sqlite:///data/iters.db", api_workers=3)) == 3
