"""The recovery sweep of a worker's main process: on start the worker sweeps the store for abandoned
work (a killed worker's claim) and re-enqueues it, then repeats that every ``config.RECOVERY_INTERVAL_S``
seconds. Loaded by the Celery app through ``include``; no torch.
"""
from __future__ import annotations

import logging
import sys
import threading
from typing import Any

from celery import signals

from iters_worker.config import get_worker_settings
from iters_worker.tasks import sweep_abandoned

log = logging.getLogger("iters_worker")

_stop_sweep = threading.Event()
# A worker started beside a fresh install may sweep before the API has created the tables.
NOT_MIGRATED_RETRY_S = 2.0


def schema_missing(exc: BaseException) -> bool:
    """Whether ``exc`` says the store's tables do not exist yet (SQLite, PostgreSQL)."""
    from sqlalchemy.exc import DBAPIError

    if not isinstance(exc, DBAPIError):
        return False
    orig = exc.orig
    return "no such table" in str(orig) or getattr(orig, "sqlstate", None) == "42P01"  # undefined_table


def _sweep_loop(stop: threading.Event) -> None:
    interval = get_worker_settings().recovery_interval_s
    while True:
        wait = interval
        try:
            sweep_abandoned()
        except Exception as exc:  # the store may be migrating or briefly down
            if schema_missing(exc):
                log.info("recovery sweep: the database is not migrated yet; again in %.0f s", NOT_MIGRATED_RETRY_S)
                wait = NOT_MIGRATED_RETRY_S
            else:
                log.exception("recovery sweep failed")
        if wait <= 0 or stop.wait(wait):
            return


@signals.worker_ready.connect
def _on_ready(**_: Any) -> None:
    log.info("iters worker ready (torch imported in the main process: %s)", "torch" in sys.modules)
    threading.Thread(target=_sweep_loop, args=(_stop_sweep,), daemon=True, name="iters-recovery").start()


@signals.worker_shutting_down.connect
def _on_shutdown(**_: Any) -> None:
    _stop_sweep.set()
