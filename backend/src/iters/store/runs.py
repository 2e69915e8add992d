"""Runs: creation, listing with pagination, lookup scoped to the owner, status changes, deletion."""
from __future__ import annotations

from datetime import timedelta
from typing import Any, Literal

from sqlalchemy import delete, exists, func, select, update
from sqlalchemy.orm import Session

from iters.store import claims
from iters.store.models import RUN_STATUSES, RUN_TERMINAL, Iteration, Run, utcnow


class RunNotDeletable(Exception):
    """The run cannot be deleted now: ``active`` (not stopped/done/failed) or ``claimed`` (a live
    worker still holds a claim on one of its iterations). ``str(exc)`` says what to do."""

    def __init__(self, reason: Literal["active", "claimed"], message: str) -> None:
        super().__init__(message)
        self.reason = reason


class RunNotResumable(Exception):
    """The run cannot be resumed: ``done`` (nothing left to do) or ``claimed`` (a worker is still
    finishing a chunk of the stopped run). ``str(exc)`` says what to do."""

    def __init__(self, reason: Literal["done", "claimed"], message: str) -> None:
        super().__init__(message)
        self.reason = reason


# the run parameters that are also columns of ``runs``
PARAM_COLUMNS = ("env", "env_kwargs", "k", "n", "m", "l", "p", "lmbda", "dqn", "seed", "simulated_user")


def create_run(session: Session, owner_id: int, params: dict[str, Any] | None = None, **fields: Any) -> Run:
    """Insert a run in status ``queued``.

    ``params``: the run's parameters (``RunParams``, resolved); their column copies (k, n, ...) are set
    from them. Without it, the parameters are the fields given that are ``RunParams`` names (columns such
    as k or not, such as b0_windows); the worker resolves the others against the environment's defaults.
    """
    from iters.core.params import RunParams

    if params is None:
        params = {k: fields.pop(k) for k in list(fields) if k in RunParams.model_fields and not hasattr(Run, k)}
        params.update({k: fields[k] for k in PARAM_COLUMNS if k in fields})
    unknown = [k for k in fields if not hasattr(Run, k)]
    if unknown:
        raise TypeError(f"create_run: unknown field(s) {', '.join(unknown)}")
    fields = {**{k: params[k] for k in PARAM_COLUMNS if k in params}, **fields}
    run = Run(owner_id=owner_id, status="queued", current_iteration=0, params=dict(params), **fields)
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
    """Ask a run to stop: the worker sees the status at its next safe point. True if changed."""
    return set_run_status(session, run_id, "stopped", commit=commit)


def _live_claim(run_id: int, cutoff: Any) -> Any:
    """EXISTS: an iteration of the run claimed by a worker whose heartbeat is newer than ``cutoff``."""
    beat = func.coalesce(Iteration.heartbeat_at, Iteration.claimed_at)
    return exists().where(Iteration.run_id == run_id, Iteration.claimed_by.is_not(None), beat >= cutoff)


def delete_run(
    session: Session, run_id: int, owner_id: int | None = None, *, stale_after_s: float = 60.0,
    commit: bool = True,
) -> bool:
    """Delete a finished run with its iterations, trajectories and marks. True if deleted.

    False if the run does not exist (or, with ``owner_id``, is someone else's). Raises
    :class:`RunNotDeletable` if the run is not stopped/done/failed, or if one of its iterations is
    still claimed by a worker whose heartbeat is fresher than ``stale_after_s`` (a stopped run's
    worker ends at its next safe point and releases the claim). One conditional ``DELETE``, so a
    worker cannot claim in between (claims need an active run); the children go by the foreign
    keys' ``ON DELETE CASCADE``. Cached baselines are shared by runs of the same configuration and
    stay. The run's artifact files are not touched here (the worker removes them).
    """
    cutoff = utcnow() - timedelta(seconds=stale_after_s)
    cond = [Run.id == run_id, Run.status.in_(RUN_TERMINAL), ~_live_claim(run_id, cutoff)]
    if owner_id is not None:
        cond.append(Run.owner_id == owner_id)
    res = session.execute(delete(Run).where(*cond).execution_options(synchronize_session=False))
    if res.rowcount == 1:
        run = session.get(Run, run_id)  # drop a loaded copy from the session, if any
        if run is not None:
            session.expunge(run)
        if commit:
            session.commit()
        return True
    row = session.execute(select(Run.owner_id, Run.status).where(Run.id == run_id)).first()
    if row is None or (owner_id is not None and row.owner_id != owner_id):
        return False
    if row.status not in RUN_TERMINAL:
        raise RunNotDeletable("active", f"run {run_id} is {row.status}; stop it first "
                                        f"(POST /runs/{run_id}/stop), then delete it")
    index = session.scalar(select(Iteration.index).where(
        Iteration.run_id == run_id, Iteration.claimed_by.is_not(None)).order_by(Iteration.index.desc()))
    raise RunNotDeletable("claimed", f"run {run_id} is {row.status}, but a worker is still finishing a chunk "
                                     f"of iteration {index or '?'}; retry in a few seconds")


def resume_run(session: Session, run_id: int, *, stale_after_s: float = 60.0,
               commit: bool = True) -> tuple[str, int] | None:
    """Continue a stopped or failed run where it stood; the phase task to enqueue, or None.

    The run's last iteration goes on from its last completed phase (a chunk restarts from the
    previous checkpoint); a failed phase gets its attempts back. The run is ``running`` again
    (``awaiting_feedback`` if that is what its iteration waits for) and its ``error`` is cleared.
    A run that is not stopped or failed is left as it is (None: idempotent). Raises
    :class:`RunNotResumable` for a done run, or while a worker still holds a live claim on it.
    """
    from iters.store import iterations as its

    run = session.scalars(select(Run).where(Run.id == run_id).with_for_update()
                          .execution_options(populate_existing=True)).first()
    if run is None:
        raise LookupError(f"run {run_id} does not exist")
    if run.status == "done":
        raise RunNotResumable("done", f"run {run_id} is done; there is nothing left to resume")
    if run.status not in ("stopped", "failed"):
        return None
    cutoff = utcnow() - timedelta(seconds=stale_after_s)
    if session.scalar(select(_live_claim(run_id, cutoff))):
        raise RunNotResumable("claimed", f"a worker is still ending run {run_id}'s current chunk; "
                                         "retry in a few seconds")
    rows = its.list_iterations(session, run_id)
    now = utcnow()
    if rows and rows[-1].status == "failed":
        failed = claims.last_claimed_phase(rows[-1]) or "train"
        rows[-1].status = "shaping" if failed == "feedback" else "training"
    step = claims.next_step(run, rows)
    if step is not None and rows:
        name, index = step
        it = its.ensure_iteration(session, run_id, index, commit=False) if index else rows[0]
        claims.restart_attempts(it, claims.PHASE_OF_TASK[name].name)
        it.updated_at = now
    last = rows[-1].status if rows else None
    run.status = ("queued" if not rows else "awaiting_feedback" if last == "awaiting_feedback"
                  else "done" if step is None else "running")
    run.error = None
    run.updated_at = now
    session.flush()
    if commit:
        session.commit()
    return step
