"""The Celery app of the worker: ``celery -A iters_worker.app worker -Q training``.

Built from :func:`iters.queue.make_celery` (late acks, reject on worker lost, prefetch 1, visibility
timeout from settings). Torch is never imported here: training code is imported lazily inside tasks,
so the prefork parent stays torch-free; each forked child disposes the inherited DB engine. On start
the worker sweeps the store for abandoned work (a killed worker's claim) and re-enqueues it, then
repeats that every ``ITERS_RECOVERY_INTERVAL_S`` seconds.
"""
from __future__ import annotations

import logging
import threading
from typing import Any

from celery import signals

from iters.queue import make_celery
from iters_worker.config import get_worker_settings

log = logging.getLogger("iters_worker")

app = make_celery(get_worker_settings(), name="iters_worker")
app.conf.update(
    include=["iters_worker.tasks"],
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


def _sweep_loop(stop: threading.Event) -> None:
    from iters_worker.tasks import sweep_abandoned

    interval = get_worker_settings().recovery_interval_s
    while True:
        try:
            sweep_abandoned()
        except Exception:  # the store may be migrating or briefly down
            log.exception("recovery sweep failed")
        if interval <= 0 or stop.wait(interval):
            return


_stop_sweep = threading.Event()


@signals.worker_ready.connect
def _on_ready(**_: Any) -> None:
    import sys

    log.info("iters worker ready (torch imported in the main process: %s)", "torch" in sys.modules)
    threading.Thread(target=_sweep_loop, args=(_stop_sweep,), daemon=True, name="iters-recovery").start()


@signals.worker_shutting_down.connect
def _on_shutdown(**_: Any) -> None:
    _stop_sweep.set()
