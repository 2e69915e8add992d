"""A run's own parameters the worker meets before it starts: env kwargs the environment rejects (where the
API could not build the environment to check them) stop the run with what to fix, at once and without
retries, instead of failing it after every attempt (a person's input never fails a run)."""
from __future__ import annotations

import logging
from typing import Any

from sqlalchemy.orm import Session

from iters.core.envs.check import env_kwargs_problem
from iters.store import claims
from iters.store import runs as runs_repo
from iters.store.models import Run

__all__ = ["env_problem", "stop_unstartable"]

log = logging.getLogger("iters_worker")


def env_problem(task: Any, run: Run) -> str | None:
    """What to fix in the run's env kwargs (None: the environment builds, resets and steps with them)."""
    return env_kwargs_problem(task, {**(task.env_kwargs or {}), **(run.env_kwargs or {})})


def stop_unstartable(session: Session, run_id: int, index: int, worker: str, problem: str) -> None:
    """The run is stopped with ``problem`` as its error (no traceback) and the claim released."""
    log.warning("run %s not started: %s", run_id, problem)
    runs_repo.set_run_status(session, run_id, "stopped",
                             error=f"not started: {problem}. Start a new run with other env_kwargs")
    claims.release_claim(session, run_id, index, worker)
