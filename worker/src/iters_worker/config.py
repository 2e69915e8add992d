"""Worker settings: the shared :class:`iters.settings.Settings` plus the worker's own, and its timings.

Only infrastructure lives here (attempts, threads, timings, the steps class). How a run trains
is the run's own: its stored parameters (``runs.params``, :class:`iters.core.params.RunParams`), so two
workers with different environments train a run the same way."""
from __future__ import annotations

import os
import socket
from functools import lru_cache
from pathlib import Path
from iters.core.run_dir import RunDir
from iters.settings import Settings


# The worker's internal timings. Deployers have no reason to change them; the tests shorten them with
# the ITERS_* overrides below (test hooks, tests/README.md).
HEARTBEAT_S = 5.0  # claim heartbeat; a claim goes stale after ITERS_STALE_AFTER_S (six missed beats)
RECOVERY_INTERVAL_S = 10.0  # the worker's sweep for abandoned work (0 disables the periodic sweep)
# Unclaimed work that did not move for this long is re-enqueued (at most once per period and claim); a
# duplicate is a no-op, so this only bounds the extra messages of a long queue.
REQUEUE_AFTER_S = 60.0
PROGRESS_EVERY = 200  # the core reports progress every this many steps ...
PROGRESS_INTERVAL_S = 1.0  # ... and the store is written at most once per interval
RETRY_COUNTDOWN_S = 2.0  # seconds before a retry of a failed task

# Fields that are test hooks, not deployment settings (tests/README.md documents them).
TEST_HOOKS = frozenset({"heartbeat_s", "recovery_interval_s", "requeue_after_s", "progress_every",
                        "progress_interval_s", "retry_countdown_s", "steps"})


class WorkerSettings(Settings):
    """``ITERS_*`` variables; the extra ones only matter to the worker (docs/configuration.md).
    The fields in :data:`TEST_HOOKS` default to the constants above and are overridden by tests only."""

    # Claims per (iteration, phase) before the iteration (and the run) is marked failed.
    max_attempts: int = 3
    # How long a follow-up task is retried (with backoff) while the broker is unreachable; after
    # that it is noted in the store and the sweep sends it once the broker is back.
    enqueue_retry_s: float = 20.0
    # torch threads of training, summary and evaluation (how fast, never what a run learns).
    torch_threads: int = 1
    # ---- test hooks
    heartbeat_s: float = HEARTBEAT_S
    requeue_after_s: float = REQUEUE_AFTER_S
    progress_interval_s: float = PROGRESS_INTERVAL_S
    progress_every: int = PROGRESS_EVERY
    recovery_interval_s: float = RECOVERY_INTERVAL_S
    retry_countdown_s: float = RETRY_COUNTDOWN_S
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
