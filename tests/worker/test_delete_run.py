"""A deleted run: the worker removes its files, and its tasks end quietly."""
from __future__ import annotations

import importlib

import pytest
from sqlalchemy import delete

from iters.store import iterations as its
from iters.store.models import Run
from iters.store.runs import stop_run
from iters_worker import pipeline
from iters_worker.config import run_dir

from .conftest import FakeSteps, new_run
from .test_pipeline import ctx_for


def _files(settings, run_id: int):
    d = run_dir(settings, run_id)
    (d / "checkpoints" / "iter_1").mkdir(parents=True)
    (d / "checkpoints" / "iter_1" / "model.zip").write_bytes(b"x" * 100)
    (d / "config.json").write_text("{}")
    return d


def _delete(factory, run_id: int) -> None:
    with factory() as s:
        s.execute(delete(Run).where(Run.id == run_id))
        s.commit()


def test_remove_run_files_removes_only_that_directory_and_ignores_a_missing_one(store, settings):
    _, factory = store
    gone, kept = new_run(factory), new_run(factory)
    d_gone, d_kept = _files(settings, gone), _files(settings, kept)
    _delete(factory, gone)
    assert pipeline.remove_run_files(settings, gone, factory) is True
    assert not d_gone.exists() and d_kept.exists()
    assert pipeline.remove_run_files(settings, gone, factory) is False  # already gone: fine
    assert pipeline.remove_run_files(settings, 12345, factory) is False  # never had files
    # a run that still exists keeps its files (a stray message must not wipe a live run)
    assert pipeline.remove_run_files(settings, kept, factory) is False
    assert (d_kept / "config.json").exists()


def test_remove_run_files_rejects_non_ids_and_does_not_follow_symlinks(store, settings, tmp_path):
    for bad in (0, -1, True, "1", "../x", 1.0, None):
        with pytest.raises(ValueError):
            pipeline.remove_run_files(settings, bad)  # type: ignore[arg-type]
    outside = tmp_path / "precious"
    outside.mkdir()
    (outside / "keep.txt").write_text("keep")
    link = run_dir(settings, 7)
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(outside, target_is_directory=True)
    assert pipeline.remove_run_files(settings, 7) is True
    assert not link.exists() and not link.is_symlink()
    assert (outside / "keep.txt").read_text() == "keep"


def test_the_celery_task_removes_the_files(store, settings, monkeypatch):
    _, factory = store
    monkeypatch.setenv("ITERS_BROKER_URL", "memory://")
    from iters_worker import config, db

    config.get_worker_settings.cache_clear()
    try:
        tasks = importlib.import_module("iters_worker.tasks")
        monkeypatch.setattr(tasks, "get_worker_settings", lambda: settings)
        monkeypatch.setattr(db, "session_factory", lambda: factory)
        run_id = new_run(factory)
        d = _files(settings, run_id)
        _delete(factory, run_id)
        assert tasks.delete_run_files.apply(kwargs={"run_id": run_id}).get() == "removed"
        assert not d.exists()
        assert tasks.delete_run_files.apply(kwargs={"run_id": run_id}).get() == "nothing to remove"
    finally:
        config.get_worker_settings.cache_clear()


def test_tasks_for_a_deleted_run_finish_quietly(any_store, settings):
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory)
    pipeline.start_run(ctx, run_id)
    with factory() as s:
        stop_run(s, run_id)
    _delete(factory, run_id)
    # e.g. a train task still waiting in the queue, or a late redelivery: nothing to claim, no error
    assert pipeline.start_run(ctx, run_id) == []
    assert pipeline.train_iteration(ctx, run_id, 1) == []
    assert pipeline.apply_feedback(ctx, run_id, 1) == []
    assert pipeline.recover(ctx) == []
    assert steps.calls == [("init", 0)]
    with factory() as s:
        assert its.list_iterations(s, run_id) == []  # nothing recreated


def test_a_run_deleted_under_a_working_chunk_ends_it_without_retries(any_store, settings):
    """A worker whose claim went stale (deleted meanwhile) fails at its next step: that is a stop."""
    _, factory = any_store
    steps = FakeSteps()
    ctx = ctx_for(factory, settings, steps)
    run_id = new_run(factory)
    pipeline.start_run(ctx, run_id)

    def deleted_then_files_missing(i: int) -> None:
        _delete(factory, run_id)
        raise FileNotFoundError("checkpoint of chunk 0 vanished")

    steps.on_train = deleted_then_files_missing
    with pytest.raises(pipeline.RunStopped, match="deleted"):
        pipeline.train_iteration(ctx, run_id, 1)

    # deleted with no error of the core's: the next safe point (progress) or write ends it
    run2 = new_run(factory)
    steps.on_train = lambda i: _delete(factory, run2)
    pipeline.start_run(ctx, run2)
    with pytest.raises((pipeline.RunStopped, pipeline.ops.ClaimLost)):
        pipeline.train_iteration(ctx, run2, 1)
    with factory() as s:
        assert s.get(Run, run2) is None and its.list_iterations(s, run2) == []
