"""Worker-side use of the store (``iters.store.iterations`` etc.): claims with a per-phase attempt cap,
fenced writes, the auto user's marks and the sweep for abandoned work.

A claim on (run, iteration, phase) lives in the iteration row (``iters.store.iterations.claim_iteration``);
writes made under it check that this worker still holds it, so a worker declared dead that wakes up
cannot overwrite its successor's work. Phases: ``init`` (B⁽⁰⁾ + baselines, on iteration 1),
``train`` (chunk + summary; iteration in ``training``), ``feedback`` (iteration in ``shaping``).
The claim itself and its control state (the claim log, from which the attempt count comes; the
phases done; the sweep's re-enqueues) are :mod:`iters.store.claims`'.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import timedelta, timezone
from typing import Any, Sequence

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from iters.core.explanations import MarkSpec, explanation_to_dict
from iters.store import claims
from iters.store import iterations as its
from iters.store import marks as marks_repo
from iters.store import runs as runs_repo
from iters.store.models import RUN_TERMINAL, Iteration, Run, User, utcnow

SIMULATED_USER = "simulated-user"


class ClaimLost(RuntimeError):
    """Another worker took over this claim (ours went stale) or the run moved on."""


@dataclass(frozen=True)
class Claim:
    run_id: int
    index: int
    phase: str
    worker: str
    attempt: int


@dataclass(frozen=True)
class ClaimRefused:
    """``done`` (nothing to do), ``busy`` (held by a live worker), ``failed``, ``stopped``."""

    reason: str
    detail: str = ""


def _aware(t: Any) -> Any:
    if t is not None and t.tzinfo is None:  # SQLite gives naive datetimes back
        return t.replace(tzinfo=timezone.utc)
    return t


def claim(
    session: Session, run_id: int, index: int, phase: str, worker: str, *,
    stale_after_s: float, max_attempts: int,
) -> Claim | ClaimRefused:
    """Claim (run, index, phase); at most ``max_attempts`` claims per phase, then the iteration fails."""
    run = session.get(Run, run_id)
    if run is None or run.status in RUN_TERMINAL:
        session.rollback()
        return ClaimRefused("stopped", f"run {run_id} is {run.status if run else 'missing'}")
    # a task sent before the run was reverted to an earlier iteration finds nothing to do
    if phase == "train" and index > 1:
        prev = its.get_iteration(session, run_id, index - 1)
        if prev is None or prev.status != "done":
            session.rollback()
            return ClaimRefused("done", f"iteration {index - 1} of run {run_id} is "
                                        f"{prev.status if prev else 'missing'}: no chunk {index} to train")
    if phase == "feedback" and its.get_iteration(session, run_id, index) is None:
        session.rollback()
        return ClaimRefused("done", f"run {run_id} has no iteration {index}")
    try:
        it = its.ensure_iteration(session, run_id, index)
    except LookupError:  # deleted since the check above
        session.rollback()
        return ClaimRefused("stopped", f"run {run_id} is missing")
    if phase in claims.phases_done(it) or it.status in ("done", "failed"):
        return ClaimRefused("done", f"iteration {index} is {it.status}; {phase} done")
    if phase == "init" and it.status != "training":
        return ClaimRefused("done", f"iteration {index} is {it.status}")
    if not claims.claim_iteration(session, run_id, index, phase, worker, stale_after_s=stale_after_s):
        session.expire_all()
        run, it = session.get(Run, run_id), its.get_iteration(session, run_id, index)
        if run is None or run.status in RUN_TERMINAL:
            return ClaimRefused("stopped", f"run {run_id} is {run.status if run else 'missing'}")
        if it is not None and it.status != (claims.PHASES[phase].status or it.status):
            return ClaimRefused("done", f"iteration {index} is {it.status}")
        return ClaimRefused("busy", f"held by {it.claimed_by if it else '?'} ({it.claim_phase if it else ''})")
    session.expire_all()
    it = its.get_iteration(session, run_id, index)
    assert it is not None
    attempt = claims.log_claim(it, phase, worker)
    session.commit()
    c = Claim(run_id, index, phase, worker, attempt)
    if attempt > max_attempts:
        msg = f"{phase} gave up after {max_attempts} attempts; last error: {it.last_error or 'worker lost'}"
        its.set_iteration_status(session, run_id, index, "failed", error=msg)
        claims.release_claim(session, run_id, index, worker)
        return ClaimRefused("failed", msg)
    return c


def _held(session: Session, c: Claim) -> Iteration:
    session.expire_all()
    it = its.get_iteration(session, c.run_id, c.index)
    if it is None or it.claimed_by != c.worker or it.claim_phase != c.phase:
        raise ClaimLost(f"run {c.run_id} iteration {c.index}: {c.phase} claim of {c.worker} lost")
    return it


def ensure_held(session: Session, c: Claim) -> None:
    """Raise :class:`ClaimLost` unless this worker still holds the claim."""
    _held(session, c)


def heartbeat(session: Session, c: Claim) -> bool:
    return claims.heartbeat(session, c.run_id, c.index, c.worker)


def set_progress(session: Session, c: Claim, steps_done: int, total: int) -> bool:
    return its.set_progress(session, c.run_id, c.index, steps_done / max(1, total), steps_done=steps_done,
                            worker_id=c.worker)


def set_activity(session: Session, c: Claim, phase: str, done: int, total: int) -> None:
    """What the claimed phase is doing now, in ``timings["activity"]`` (phase, done, total, when the phase
    began, when this was written, and the claim: its phase and attempt); fenced, commits. The API shows it
    while that claim is held."""
    it = _held(session, c)
    t = dict(it.timings or {})
    now = utcnow().isoformat()
    prev = t.get("activity") or {}
    same = (prev.get("phase"), prev.get("claim"), prev.get("of")) == (phase, c.attempt, c.phase)
    t["activity"] = {"phase": phase, "done": int(done), "total": int(total), "since": prev.get("since") if same else now,
                     "at": now, "claim": c.attempt, "of": c.phase}
    it.timings = t
    session.commit()


def record(session: Session, c: Claim, *, metrics: dict | None = None, timings: dict | None = None,
           status: str | None = None, phase_done: bool = False, release: bool = False) -> None:
    """Merge metrics and this phase's timings, set the status, finish/release the phase; fenced."""
    it = _held(session, c)
    t = dict(it.timings or {})
    if timings:
        t[c.phase] = {**t.get(c.phase, {}), **timings}
    if phase_done:
        claims.finish_phase(it, c.phase)
    its.record_metrics(session, c.run_id, c.index, metrics=metrics, timings=t, commit=False)
    if status is not None:
        its.set_iteration_status(session, c.run_id, c.index, status, commit=False)
    session.commit()
    if release:
        claims.release_claim(session, c.run_id, c.index, c.worker)


def release_with_error(session: Session, c: Claim, error: str) -> None:
    """Record the error on the iteration and give the claim up (a retry may take it at once)."""
    it = its.get_iteration(session, c.run_id, c.index)
    if it is not None and it.claimed_by == c.worker:
        it.last_error = error[:10_000]
        session.commit()
        claims.release_claim(session, c.run_id, c.index, c.worker)


def fail(session: Session, c: Claim, error: str) -> None:
    """The phase gave up: iteration and run ``failed`` with the reason."""
    its.set_iteration_status(session, c.run_id, c.index, "failed", error=error)
    claims.release_claim(session, c.run_id, c.index, c.worker)


def hand_back(session: Session, c: Claim, rejected: dict[int, str]) -> None:
    """Marks the worker could not use: rejected with their reasons, the iteration back to awaiting
    feedback, the claim released; fenced."""
    _held(session, c)
    its.hand_back_feedback(session, c.run_id, c.index, rejected, commit=False)
    session.commit()
    claims.release_claim(session, c.run_id, c.index, c.worker)


def simulated_user_id(session: Session) -> int:
    """The user 'simulated-user', author of the marks made inside the worker (created on first use)."""
    uid = session.scalar(select(User.id).where(User.name == SIMULATED_USER))
    if uid is None:
        try:
            with session.begin_nested():
                session.add(User(name=SIMULATED_USER, token_hash=None, is_local=False))
        except IntegrityError:
            pass
        uid = session.scalar(select(User.id).where(User.name == SIMULATED_USER))
        session.commit()
    return int(uid)


def add_auto_marks(session: Session, c: Claim, marks: Sequence[MarkSpec]) -> int:
    """Store the built-in user's marks once; a retry adds none."""
    it = _held(session, c)
    if marks_repo.list_marks(session, it.id):
        return 0
    author = simulated_user_id(session)
    by_rank = {t.rank: t.id for t in its.trajectories_of(session, it.id)}
    for m in marks:
        marks_repo.add_mark(session, it.id, by_rank[m.trajectory], m.start_step, m.end_step,
                            explanation_to_dict(m.explanation), author)
    session.commit()
    return len(marks)


def abandoned_work(session: Session, stale_after_s: float, requeue_after_s: float) -> list[tuple[str, int, int]]:
    """(task, run_id, iteration) for active runs whose current step nobody is doing.

    - a claim whose heartbeat is older than ``stale_after_s``: its worker died mid-task (with Redis
      the unacked message would only come back after the visibility timeout; the SQLAlchemy
      transport never redelivers it);
    - a task that could not be sent (:func:`claims.enqueue_failed`: the broker was down): at once;
    - unclaimed work that did not move for ``requeue_after_s``: a follow-up task lost between a commit
      and its enqueue (or still waiting behind long chunks in the queue: then the copy is a no-op).
    Each (iteration, task) is re-enqueued at most once per ``requeue_after_s`` and claim (noted by
    :func:`mark_requeued` in the iteration's ``requeued``), so busy workers do not collect duplicates while a
    second death in another phase, or of the next claimer, is found at once. Iterations awaiting
    feedback are left alone. The caller marks each item once it was sent.
    """
    now = utcnow()
    stale_cut = now - timedelta(seconds=stale_after_s)
    quiet_cut = now - timedelta(seconds=requeue_after_s)
    out: list[tuple[str, int, int]] = []
    for run in session.scalars(select(Run).where(Run.status.not_in(RUN_TERMINAL))).all():
        rows = its.list_iterations(session, run.id)
        if not rows:
            if _aware(run.updated_at) < quiet_cut:
                out.append(("start_run", run.id, 0))
            continue
        last = rows[-1]
        if last.status in ("awaiting_feedback", "failed"):
            continue
        send_failed = claims.enqueue_failed(last)
        if last.claimed_by is not None:
            beat = _aware(last.heartbeat_at) or _aware(last.claimed_at)
            if beat is not None and beat >= stale_cut:
                continue  # a live worker is on it
        elif (_aware(last.updated_at) or now) >= quiet_cut and not send_failed:
            continue
        step = claims.next_step(run, rows)
        if step is None:
            if last.status == "done":  # the last iteration is done: the run is finished
                runs_repo.set_run_status(session, run.id, "done")
            continue
        name, index = step
        if not send_failed and claims.requeued_since_last_claim(last, name, quiet_cut):
            continue
        out.append((name, run.id, index))
    return out


def mark_requeued(session: Session, name: str, run_id: int) -> None:
    """Note that ``name`` was re-enqueued for the run's last iteration (the throttle of
    :func:`abandoned_work`); clears a noted enqueue failure. Commits."""
    rows = its.list_iterations(session, run_id)
    if not rows:
        run = session.get(Run, run_id)
        if run is not None:
            run.updated_at = utcnow()
            session.commit()
        return
    last = rows[-1]
    claims.note_requeued(last, name)
    session.commit()
