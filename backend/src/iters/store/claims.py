"""The claim protocol: which worker holds which phase of an iteration, and the control state around it.

A run moves through phases (:data:`PHASES`): ``init`` (B⁽⁰⁾ and baselines, on iteration 1), ``train``
(a chunk and its summary; the iteration is ``training``) and ``feedback`` (the marks learned; the
iteration is ``shaping``). A worker claims (run, iteration, phase) with one conditional UPDATE
(:func:`claim_iteration`), keeps it with heartbeats and releases it at the end of the phase; a claim
without a heartbeat for ``stale_after_s`` belongs to a dead worker and is taken over. The iteration row
holds the claim (``claim_phase``, ``claimed_by``, ``claimed_at``, ``heartbeat_at``) and the protocol's
control state in columns of their own: ``claims`` (every claim, with its attempt number; claims voided
by a resume or by feedback handed back do not count), ``phases_done``, ``requeued`` (the recovery
sweep's re-enqueues by task) and ``enqueue_failed_at`` (a phase task that could not be sent, until it is
sent). Iteration statuses: ``training`` → ``awaiting_feedback`` → ``shaping`` →
``done`` (or ``failed``).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session

from iters.store.models import RUN_TERMINAL, Iteration, Run, utcnow


@dataclass(frozen=True)
class Phase:
    """One phase of the protocol: the worker task that runs it and the status a claim on it needs."""

    name: str
    task: str  # the task's short name (what the sweep and the API's resume speak of)
    status: str | None  # the iteration status a claim needs (None: any)

    @property
    def queue_task(self) -> str:
        """The Celery task's registered name (``iters.queue``'s constants)."""
        return f"iters.{self.task}"


PHASES: dict[str, Phase] = {p.name: p for p in (
    Phase("init", "start_run", None),
    Phase("train", "train_iteration", "training"),
    Phase("feedback", "apply_feedback", "shaping"),
)}
PHASE_OF_TASK: dict[str, Phase] = {p.task: p for p in PHASES.values()}


def claim_iteration(session: Session, run_id: int, index: int, phase: str, worker_id: str,
                    stale_after_s: float = 300.0) -> bool:
    """Atomically claim (run, iteration, phase) for ``worker_id``; True if this worker now holds it.

    One conditional UPDATE, so two workers never both succeed. It succeeds when the iteration is
    unclaimed, already held by ``worker_id`` (a redelivered task resumes), claimed for another phase,
    or held by a worker whose heartbeat is older than ``stale_after_s`` (a dead worker's claim is
    taken over). The iteration must be in the phase's status (:data:`PHASES`) and the run must not be
    stopped/done/failed. Increments ``attempts``. Commits.
    """
    now = utcnow()
    cutoff = now - timedelta(seconds=stale_after_s)
    active_run = select(Run.id).where(Run.id == run_id, Run.status.not_in(RUN_TERMINAL))
    cond = [
        Iteration.run_id == run_id,
        Iteration.index == index,
        Iteration.run_id.in_(active_run),
        or_(
            Iteration.claimed_by.is_(None),
            Iteration.claimed_by == worker_id,
            Iteration.claim_phase.is_(None),
            Iteration.claim_phase != phase,
            Iteration.heartbeat_at.is_(None),
            Iteration.heartbeat_at < cutoff,
        ),
    ]
    if PHASES[phase].status is not None:
        cond.append(Iteration.status == PHASES[phase].status)
    res = session.execute(
        update(Iteration)
        .where(*cond)
        .values(claim_phase=phase, claimed_by=worker_id, claimed_at=now, heartbeat_at=now,
                attempts=Iteration.attempts + 1, updated_at=now)
        .execution_options(synchronize_session=False)
    )
    session.commit()
    return res.rowcount == 1


def _update_held(session: Session, run_id: int, index: int, worker_id: str, **values: Any) -> bool:
    """Set ``values`` on the iteration if ``worker_id`` holds its claim; whether it did. Commits."""
    res = session.execute(
        update(Iteration)
        .where(Iteration.run_id == run_id, Iteration.index == index, Iteration.claimed_by == worker_id)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    session.commit()
    return res.rowcount == 1


def heartbeat(session: Session, run_id: int, index: int, worker_id: str) -> bool:
    """Refresh the claim's heartbeat; False if ``worker_id`` no longer holds the claim. Commits."""
    return _update_held(session, run_id, index, worker_id, heartbeat_at=utcnow())


def release_claim(session: Session, run_id: int, index: int, worker_id: str) -> bool:
    """Give up the claim held by ``worker_id`` (end of a phase). Commits."""
    return _update_held(session, run_id, index, worker_id, claimed_by=None, claim_phase=None, heartbeat_at=None)


# ---- control state ------------------------------------------------------------------------------
def log_claim(it: Iteration, phase: str, worker: str) -> int:
    """Log a claim just made on ``it`` (not committed); its attempt number for the phase."""
    attempt = 1 + sum(1 for c in it.claims or [] if c.get("phase") == phase and not c.get("void"))
    it.claims = [*(it.claims or []), {"phase": phase, "worker": worker, "attempt": attempt,
                                      "at": utcnow().isoformat(), "steps_done": it.steps_done}]
    return attempt


def phases_done(it: Iteration) -> list[str]:
    """The phases of an iteration that finished."""
    return list(it.phases_done or [])


def finish_phase(it: Iteration, phase: str) -> None:
    """``phase`` of ``it`` finished (not committed)."""
    it.phases_done = sorted(set(it.phases_done or []) | {phase})


def restart_attempts(it: Iteration, phase: str) -> None:
    """Void the claims logged for ``phase``: the next claim is attempt 1 again (not committed).

    For a resumed run, and for feedback handed back because of rejected marks: neither is a failed attempt.
    """
    it.claims = [{**c, "void": True} if c.get("phase") == phase else c for c in it.claims or []]


def last_claimed_phase(it: Iteration) -> str | None:
    """The phase of the latest counted claim of the iteration, if any."""
    counted = [c for c in it.claims or [] if not c.get("void")]
    return counted[-1].get("phase") if counted else None


def claims_of(it: Iteration, phase: str | None) -> list[dict[str, Any]]:
    """The claims logged for ``phase`` (all of them for None), oldest first."""
    return [c for c in it.claims or [] if phase is None or c.get("phase") == phase]


def note_enqueue_failed(it: Iteration) -> None:
    """A phase task for ``it`` could not be sent now (the broker was down): the recovery sweep sends it as
    soon as it can, without waiting for the work to look abandoned (not committed)."""
    it.enqueue_failed_at = utcnow()


def enqueue_failed(it: Iteration) -> bool:
    """Whether a phase task for ``it`` could not be sent and was not sent since."""
    return it.enqueue_failed_at is not None


def note_requeued(it: Iteration, task: str) -> None:
    """``task`` was re-enqueued for ``it`` now, after as many claims as it has; a noted enqueue failure is
    over (not committed)."""
    it.requeued = {**(it.requeued or {}), task: {"at": utcnow().isoformat(), "claims": len(it.claims or [])}}
    it.enqueue_failed_at = None


def requeued_since_last_claim(it: Iteration, task: str, since: datetime) -> bool:
    """Whether ``task`` was re-enqueued for ``it`` after ``since`` and no claim came since."""
    prev = (it.requeued or {}).get(task)
    return bool(prev and prev.get("claims") == len(it.claims or [])
                and datetime.fromisoformat(prev["at"]) >= since)


def next_step(run: Run, rows: Sequence[Iteration]) -> tuple[str, int] | None:
    """The phase task a run needs next, from its iterations: ``("start_run", 0)``,
    ``("train_iteration", i)`` or ``("apply_feedback", i)``; None while it awaits feedback, once its
    last iteration failed, or when all n iterations are done."""
    if not rows:
        return ("start_run", 0)
    last = rows[-1]
    if last.status == "training":
        init_done = "init" in phases_done(rows[0])
        return ("train_iteration", last.index) if init_done or last.index > 1 else ("start_run", 0)
    if last.status == "shaping":
        return ("apply_feedback", last.index)
    if last.status == "done" and last.index < run.n:
        return ("train_iteration", last.index + 1)
    return None
