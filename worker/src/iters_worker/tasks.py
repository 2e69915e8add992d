"""Celery tasks: thin adapters over :mod:`iters_worker.pipeline`.

Each task runs one phase and enqueues its follow-ups after the phase committed. A redelivered or
duplicate message is a no-op (the DB claim). A failed phase is retried up to ``max_attempts`` in all
(the claim log in the iteration counts attempts, so retries and redeliveries share the cap) with the
reason recorded in ``iteration.last_error``; then the iteration and the run are failed.
A stopped run ends at the next safe point (progress callback, between phases); a task for a deleted run
finds nothing to claim and ends quietly. ``iters.delete_run_files`` removes a deleted run's artifacts.
Follow-ups are sent with retries and backoff while the broker is unreachable; one that still could not
be sent is noted in the store, and the worker's recovery sweep sends it once the broker is back.
"""
from __future__ import annotations

import logging
from functools import lru_cache
from typing import Any, Callable

from celery import Task
from sqlalchemy.exc import OperationalError

from iters.queue import APPLY_FEEDBACK, DELETE_RUN_FILES, START_RUN, TRAIN_ITERATION, TRAINING_QUEUE
from iters.store.claims import PHASE_OF_TASK
from iters_worker import pipeline
from iters_worker.app import app
from iters_worker.config import get_worker_settings, worker_id
from iters_worker.store_ops import ClaimLost

log = logging.getLogger("iters_worker")



@lru_cache
def _steps() -> pipeline.Steps:
    import importlib

    module, _, cls = get_worker_settings().steps.partition(":")
    return getattr(importlib.import_module(module), cls)()  # the core (torch) only now, in the child


def context() -> pipeline.Context:
    from iters_worker.db import session_factory

    return pipeline.Context(session_factory=session_factory(), settings=get_worker_settings(),
                            worker=worker_id(), steps=_steps())


def retry_policy(total_s: float) -> dict[str, Any]:
    """kombu's publish retry policy: waits of 0.5, 1.5, 2.5, then 3 s each, for about ``total_s``."""
    waits, t = 0, 0.0
    while t < total_s:
        t += min(0.5 + waits, 3.0)
        waits += 1
    return {"max_retries": max(1, waits), "interval_start": 0.5, "interval_step": 1.0, "interval_max": 3.0}


def enqueue(follow_ups: list[pipeline.NextTask], note_failures: bool = True) -> list[pipeline.NextTask]:
    """Send the follow-up tasks, each retried for ``enqueue_retry_s`` while the broker is unreachable;
    returns those that could not be sent (noted in the store for the sweep unless ``note_failures``
    is false)."""
    policy = retry_policy(get_worker_settings().enqueue_retry_s)
    unsent: list[pipeline.NextTask] = []
    for name, kwargs in follow_ups:
        try:
            app.send_task(PHASE_OF_TASK[name].queue_task, kwargs=kwargs, queue=TRAINING_QUEUE, retry=True,
                          retry_policy=policy)
        except Exception as exc:  # kombu's OperationalError, a Redis connection error...
            log.error("could not enqueue %s%s (the recovery sweep will): %s", name, kwargs, exc)
            unsent.append((name, kwargs))
    if unsent and note_failures:
        _note_unsent(unsent)
    return unsent


def _note_unsent(unsent: list[pipeline.NextTask]) -> None:
    from iters.store import iterations as its
    from iters_worker.db import session_factory

    try:
        with session_factory()() as s:
            for _, kwargs in unsent:
                if "iteration" in kwargs:
                    its.note_enqueue_failed(s, int(kwargs["run_id"]), int(kwargs["iteration"]))
    except Exception:  # the store is down too: the sweep finds the work once it looks abandoned
        log.exception("could not note the unsent follow-ups %s", unsent)


def _execute(task: Task, fn: Callable[..., list[pipeline.NextTask]], *args: Any) -> str:
    try:
        follow = fn(context(), *args)
    except (pipeline.RunStopped, ClaimLost) as exc:
        log.warning("%s%s ended early: %s", task.name, args, exc)
        return "ended"
    except pipeline.PhaseError as exc:
        if exc.final:
            log.error("%s%s failed for good: %s", task.name, args, exc)
            return "failed"
        s = get_worker_settings()
        raise task.retry(exc=exc, countdown=s.retry_countdown_s, max_retries=s.max_attempts)
    enqueue(follow)
    return "ok"


# A store that is briefly unreachable (before any claim is taken) retries with backoff.
_opts: dict[str, Any] = {"bind": True, "acks_late": True, "reject_on_worker_lost": True,
                         "autoretry_for": (OperationalError,), "retry_backoff": True, "max_retries": 5}


@app.task(name=START_RUN, **_opts)
def start_run(self: Task, run_id: int) -> str:
    """Build B⁽⁰⁾ (and cached baselines when asked), then enqueue train_iteration(1)."""
    return _execute(self, pipeline.start_run, int(run_id))


@app.task(name=TRAIN_ITERATION, **_opts)
def train_iteration(self: Task, run_id: int, iteration: int) -> str:
    """Train chunk ``iteration``, store its summary and metrics; await feedback (or auto-answer)."""
    return _execute(self, pipeline.train_iteration, int(run_id), int(iteration))


@app.task(name=APPLY_FEEDBACK, **_opts)
def apply_feedback(self: Task, run_id: int, iteration: int) -> str:
    """Apply the iteration's marks, retrain R_s, then enqueue the next chunk or finish the run."""
    return _execute(self, pipeline.apply_feedback, int(run_id), int(iteration))


@app.task(name=DELETE_RUN_FILES, **_opts)
def delete_run_files(self: Task, run_id: int) -> str:
    """Remove a deleted run's artifact directory (sent by the API after the delete; no torch)."""
    from iters_worker.db import session_factory

    removed = pipeline.remove_run_files(get_worker_settings(), int(run_id), session_factory())
    return "removed" if removed else "nothing to remove"


def sweep_abandoned() -> list[pipeline.NextTask]:
    """Re-enqueue work abandoned by dead workers (runs in the worker's main process; no torch)."""
    from iters_worker.db import session_factory

    ctx = pipeline.Context(session_factory=session_factory(), settings=get_worker_settings(),
                           worker=worker_id(), steps=None)  # type: ignore[arg-type]
    return pipeline.recover(ctx, send=lambda tasks: enqueue(tasks, note_failures=False))
