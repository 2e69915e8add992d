"""The Celery app of the worker: ``celery -A iters_worker.app worker -Q training``.

Built from :func:`iters.queue.make_celery` (late acks, reject on worker lost, prefetch 1, visibility
timeout from settings). Torch is never imported here: training code is imported lazily inside tasks,
so the prefork parent stays torch-free; each forked child disposes the inherited DB engine. The
recovery sweep (:mod:`iters_worker.recovery`) is loaded with the tasks.
"""
from __future__ import annotations

import logging
from typing import Any

from celery import signals

from iters.core.envs.registry import load_plugins
from iters.queue import make_celery
from iters_worker.config import get_worker_settings

log = logging.getLogger("iters_worker")
load_plugins()  # environment plug-ins: a bad one stops the worker here, before it takes any task

app = make_celery(get_worker_settings(), name="iters_worker")
app.conf.update(
    include=["iters_worker.tasks", "iters_worker.recovery"],
    worker_concurrency=1,  # one training task per worker process (override with --concurrency)
    worker_max_tasks_per_child=50,  # bound leaks of long-lived torch/SB3 state
    worker_hijack_root_logger=False,
)


@signals.worker_process_init.connect
def _child_init(**_: Any) -> None:
    """In each pool child: forget the DB connections inherited from the parent."""
    from iters_worker.db import dispose_engine

    dispose_engine()
    log.info("iters pool child ready: inherited DB connections disposed")
