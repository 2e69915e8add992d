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


def _sweep_loop(stop: threading.Event) -> None:
    interval = get_worker_settings().recovery_interval_s
    while True:
        try:
            sweep_abandoned()
        except Exception:  # the store may be migrating or briefly down
            log.exception("recovery sweep failed")
        if interval <= 0 or stop.wait(interval):
            return


@signals.worker_ready.connect
def _on_ready(**_: Any) -> None:
    log.info("iters worker ready (torch imported in the main process: %s)", "torch" in sys.modules)
    threading.Thread(target=_sweep_loop, args=(_stop_sweep,), daemon=True, name="iters-recovery").start()


@signals.worker_shutting_down.connect
def _on_shutdown(**_: Any) -> None:
    _stop_sweep.set()
