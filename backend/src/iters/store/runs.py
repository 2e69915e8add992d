"""Runs: creation, listing with pagination, lookup scoped to the owner, status changes."""
from __future__ import annotations

from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from iters.store.models import RUN_STATUSES, RUN_TERMINAL, Run, utcnow


def create_run(session: Session, owner_id: int, **fields: Any) -> Run:
    """Insert a run in status ``queued`` (fields: env, env_kwargs, k, n, m, l, p, lmbda, dqn, ...)."""
    run = Run(owner_id=owner_id, status="queued", current_iteration=0, **fields)
    session.add(run)
    session.flush()
    return run


def get_run(session: Session, run_id: int, owner_id: int | None = None) -> Run | None:
    """The run, or None if it does not exist or (when ``owner_id`` is given) belongs to someone else."""
    run = session.get(Run, run_id)
    if run is None or (owner_id is not None and run.owner_id != owner_id):
        return None
    return run


def list_runs(
    session: Session, owner_id: int, limit: int = 50, offset: int = 0, status: str | None = None
) -> tuple[list[Run], int]:
    """A page of the owner's runs, newest first, and the total count."""
    cond = [Run.owner_id == owner_id]
    if status is not None:
        cond.append(Run.status == status)
    total = session.scalar(select(func.count()).select_from(Run).where(*cond)) or 0
    rows = session.scalars(
        select(Run).where(*cond).order_by(Run.id.desc()).limit(limit).offset(offset)
    ).all()
    return list(rows), int(total)


def set_run_status(
    session: Session, run_id: int, status: str, error: str | None = None, commit: bool = True
) -> bool:
    """Set a run's status unless it is already terminal (stopped/done/failed). True if changed.

    A terminal status is never overwritten. Commits by default.
    """
    if status not in RUN_STATUSES:
        raise ValueError(f"unknown run status {status!r}")
    values: dict[str, Any] = {"status": status, "updated_at": utcnow()}
    if error is not None:
        values["error"] = error[:10_000]
    res = session.execute(
        update(Run)
        .where(Run.id == run_id, Run.status.not_in(RUN_TERMINAL))
        .values(**values)
        .execution_options(synchronize_session="fetch")
    )
    if commit:
        session.commit()
    return bool(res.rowcount)


def stop_run(session: Session, run_id: int, commit: bool = True) -> bool:
    """Ask a run to stop: the worker checks :func:`is_run_active` between chunks. True if changed."""
    return set_run_status(session, run_id, "stopped", commit=commit)


def is_run_active(session: Session, run_id: int) -> bool:
    """False once the run is stopped, done or failed (the worker should end its work)."""
    status = session.scalar(select(Run.status).where(Run.id == run_id))
    return status is not None and status not in RUN_TERMINAL
