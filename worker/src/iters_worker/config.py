"""Worker settings: the shared :class:`iters.settings.Settings` plus claim/heartbeat/retry knobs."""
from __future__ import annotations

import os
import socket
from functools import lru_cache
from pathlib import Path
from typing import Literal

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
    # Episodes unrolled for the summary (top-m of these) and for the evaluation of each policy.
    summary_episodes: int = 50
    eval_episodes: int = 100
    torch_threads: int = 1
    # R_s refit after feedback: "incremental" (changed rows + rehearsal until validation stalls) or
    # "full" (the reference's 20 epochs over all of B); bench/rs_refit_modes.py compares them.
    rs_fit: Literal["full", "incremental"] = "incremental"
    # R_s inputs scaled to [0, 1] by the window bounds (unset: on with "incremental", off with "full").
    rs_scale_inputs: bool | None = None
    # Episodes of B⁽⁰⁾ (None: the task's default, e.g. 100 for GridWorld); small in tests.
    b0_episodes: int | None = None
    # B⁽⁰⁾ windows: "all" lengths 1..l per step, or "full" (length l only: reproduces the published
    # GridWorld curves by penalising every short window; docs/ARCHITECTURE.md). Unset: the env's default.
    b0_windows: Literal["all", "full"] | None = None
    # Where rule explanations are evaluated on stored windows: "marked" (the marked steps) or "window"
    # (all l step slots, random padding included: the reference's; R_s then also penalises prefixes).
    # Unset: the environment's default.
    rule_scope: Literal["marked", "window"] | None = None
    # "module:Class" of the core steps (tests substitute a fake to exercise the queue machinery).
    steps: str = "iters_worker.steps:LoopSteps"


@lru_cache
def get_worker_settings() -> WorkerSettings:
    return WorkerSettings()


def worker_id() -> str:
    """Identifies this process in claims: host:pid."""
    return f"{socket.gethostname()}:{os.getpid()}"


def run_dir(settings: Settings, run_id: int) -> Path:
    """Artifacts of one run: checkpoints, replay buffer, B/M, R_s (``artifacts_dir/run_<id>``)."""
    return Path(settings.artifacts_dir) / f"run_{run_id}"
