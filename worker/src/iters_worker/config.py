"""Worker settings: the shared :class:`iters.settings.Settings` plus claim/heartbeat/retry knobs.

Only infrastructure lives here (where things are, threads, timings, the steps class). How a run trains
is the run's own: its stored parameters (``runs.params``, :class:`iters.core.params.RunParams`), so two
workers with different environments train a run the same way."""
from __future__ import annotations

import os
import socket
from functools import lru_cache
from pathlib import Path
from iters.core.run_dir import RunDir
from iters.settings import Settings


class WorkerSettings(Settings):
    """``ITERS_*`` variables; the extra ones only matter to the worker."""

    heartbeat_s: float = 5.0
    # Unclaimed work that did not move for this long is re-enqueued (at most once per period and
    # claim); a duplicate is a no-op, so this only bounds the extra messages of a long queue.
    requeue_after_s: float = 60.0
    # Claims per (iteration, phase) before the iteration (and the run) is marked failed.
    max_attempts: int = 3
    # The core reports progress every progress_every steps; at most one store write per interval.
    progress_interval_s: float = 1.0
    progress_every: int = 200
    # The worker's own sweep for abandoned work (0 disables the periodic sweep; startup sweep stays).
    recovery_interval_s: float = 10.0
    # How long a follow-up task is retried (with backoff) while the broker is unreachable; after
    # that it is noted in the store and the sweep sends it once the broker is back.
    enqueue_retry_s: float = 20.0
    # Seconds before a retry of a failed task.
    retry_countdown_s: float = 2.0
    # torch threads of training, summary and evaluation (how fast, never what a run learns).
    torch_threads: int = 1
    # "module:Class" of the core steps (tests substitute a fake to exercise the queue machinery).
    steps: str = "iters_worker.steps:LoopSteps"


@lru_cache
def get_worker_settings() -> WorkerSettings:
    return WorkerSettings()


def worker_id() -> str:
    """Identifies this process in claims: host:pid."""
    return f"{socket.gethostname()}:{os.getpid()}"


def run_dir(settings: Settings, run_id: int) -> Path:
    """Artifacts of one run: checkpoints, replay buffer, B/M, R_s (:class:`iters.core.run_dir.RunDir`)."""
    return RunDir.of(settings.artifacts_dir, run_id).root
