"""The worker's recovery sweep beside a fresh install: a store without tables yet is waited for (one line
in the log, another sweep soon), every other failure is logged with its traceback."""
from __future__ import annotations

import logging
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.exc import DBAPIError

from iters_worker import recovery


def _missing_table_error(tmp_path: Path) -> DBAPIError:
    engine = create_engine(f"sqlite:///{tmp_path / 'empty.db'}")
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT id FROM runs"))
    except DBAPIError as exc:
        return exc
    finally:
        engine.dispose()
    raise AssertionError("the query on an empty database did not fail")


def test_a_missing_table_is_told_apart_from_other_errors(tmp_path: Path) -> None:
    assert recovery.schema_missing(_missing_table_error(tmp_path))
    assert not recovery.schema_missing(RuntimeError("no such table: runs"))  # not from the database
    engine = create_engine(f"sqlite:///{tmp_path / 'other.db'}")
    with engine.connect() as conn, pytest.raises(DBAPIError) as other:
        conn.execute(text("SELEC 1"))
    engine.dispose()
    assert not recovery.schema_missing(other.value)


def _run_loop(monkeypatch: pytest.MonkeyPatch, outcomes: list[BaseException | None]) -> int:
    calls = [0]
    stop = threading.Event()

    def sweep() -> None:
        calls[0] += 1
        outcome = outcomes.pop(0)
        if not outcomes:
            stop.set()
        if outcome is not None:
            raise outcome

    monkeypatch.setattr(recovery, "sweep_abandoned", sweep)
    monkeypatch.setattr(recovery, "NOT_MIGRATED_RETRY_S", 0.01)
    monkeypatch.setattr(recovery, "get_worker_settings", lambda: SimpleNamespace(recovery_interval_s=0.01))
    thread = threading.Thread(target=recovery._sweep_loop, args=(stop,))
    thread.start()
    thread.join(timeout=20)
    assert not thread.is_alive()
    return calls[0]


def test_the_sweep_waits_for_the_tables_without_a_traceback(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                            caplog: pytest.LogCaptureFixture) -> None:
    missing = _missing_table_error(tmp_path)
    with caplog.at_level(logging.INFO, logger="iters_worker"):
        assert _run_loop(monkeypatch, [missing, missing, None]) == 3
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert sum("not migrated yet" in r.getMessage() for r in caplog.records) == 2


def test_another_failure_is_logged_with_its_traceback(monkeypatch: pytest.MonkeyPatch,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="iters_worker"):
        assert _run_loop(monkeypatch, [RuntimeError("broker gone"), None]) == 2
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and errors[0].exc_info is not None
