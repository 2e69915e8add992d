"""What a run is doing for someone who waits: the phase a worker reports, the queue of work no worker
holds yet, and the speed this machine's workers measured on finished chunks (for an estimate).

The worker writes its phase into ``iterations.timings["activity"]`` (``iters_worker.store_ops.set_activity``);
the phases' timings (``timings["train"]``, ``["feedback"]``, ``["init"]``) are what the estimate reads.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from iters.core import activity as phases
from iters.store.claims import claims_of
from iters.store.models import RUN_TERMINAL, Iteration, Run, utcnow


def _aware(t: datetime | None) -> datetime | None:
    return t.replace(tzinfo=timezone.utc) if t is not None and t.tzinfo is None else t


def _when(s: Any) -> datetime | None:
    try:
        return _aware(datetime.fromisoformat(s)) if isinstance(s, str) else None
    except ValueError:
        return None


@dataclass(frozen=True)
class Activity:
    """``phase``: a worker phase of ``iters.core.activity``, ``waiting`` (for a worker: ``queue_position``
    1 = next), ``awaiting_feedback``, or the run's end (``stopped``, ``done``, ``failed``)."""

    phase: str
    label: str
    iteration: int | None = None
    done: int | None = None
    total: int | None = None
    unit: str = ""
    since: datetime | None = None
    eta_s: float | None = None
    queue_position: int | None = None
    busy: int = 0


def _waiting(session: Session) -> tuple[list[int], int]:
    """Run ids whose next step no worker holds, longest waiting first; and how many phases workers hold."""
    waiting: list[tuple[datetime, int]] = []
    busy = 0
    for run in session.scalars(select(Run).where(Run.status.not_in(RUN_TERMINAL))).all():
        last = session.scalars(select(Iteration).where(Iteration.run_id == run.id)
                               .order_by(Iteration.index.desc()).limit(1)).first()
        if last is None:
            waiting.append((_aware(run.created_at) or utcnow(), run.id))
        elif last.claimed_by is not None:
            busy += 1
        elif last.status in ("training", "shaping"):
            waiting.append((_aware(last.submitted_at if last.status == "shaping" else last.updated_at)
                            or utcnow(), run.id))
    return [rid for _, rid in sorted(waiting)], busy


def run_activity(session: Session, run: Run) -> Activity:
    """What ``run`` is doing now, with a progress figure (and an estimate of the time left) when a worker
    reports one, or its place in the queue when it waits for a worker."""
    if run.status in RUN_TERMINAL:
        return Activity(run.status, run.status)
    last = session.scalars(select(Iteration).where(Iteration.run_id == run.id)
                           .order_by(Iteration.index.desc()).limit(1)).first()
    if last is not None and last.status == "awaiting_feedback":
        return Activity("awaiting_feedback", "waiting for your feedback", last.index)
    if last is None or last.claimed_by is None:
        order, busy = _waiting(session)
        pos = order.index(run.id) + 1 if run.id in order else None
        return Activity("waiting", "waiting for a worker", last.index if last else None, queue_position=pos, busy=busy)
    a = (last.timings or {}).get("activity") or {}
    phase = a.get("phase")
    claims = claims_of(last, last.claim_phase)
    if not phase or (a.get("of"), a.get("claim")) != (last.claim_phase, claims[-1].get("attempt") if claims else None):
        # claimed, nothing reported yet by this claim (what is there is an earlier claim's): starting
        label = {"init": "starting the run", "train": "starting to train", "feedback": "starting to learn from the feedback"}
        return Activity(last.claim_phase or "starting", label.get(last.claim_phase or "", "starting"), last.index)
    done, total = int(a.get("done", 0)), int(a.get("total", 0))
    since, at = _when(a.get("since")), _when(a.get("at"))
    eta = None
    if since and at and done > 0 and total > done and at > since:
        eta = (total - done) * (at - since).total_seconds() / done
    return Activity(phase, phases.label(phase), last.index, done, total, phases.unit(phase), since, eta)


@dataclass(frozen=True)
class Speed:
    """Means over the last finished phases of an environment on this store's workers."""

    chunks: int
    steps_per_s: float | None
    iteration_overhead_s: float | None  # summary + evaluation + storing, per iteration
    feedback_s: float | None  # a submit's refit (augment, B/M, R_s)
    start_s: float | None  # B⁽⁰⁾ (and baselines) before the first chunk


def measured_speed(session: Session, env: str, last: int = 20) -> Speed:
    """What this machine's workers measured for ``env``: training steps per second over the last
    ``last`` finished chunks, and the mean time of the other phases."""
    rows = session.execute(
        select(Iteration.timings, Run.k, Iteration.index).join(Run, Run.id == Iteration.run_id)
        .where(Run.env == env).order_by(Iteration.id.desc()).limit(200)
    ).all()
    steps = secs = 0.0
    chunks = 0
    over: list[float] = []
    fb: list[float] = []
    start: list[float] = []
    for timings, k, index in rows:
        t = timings or {}
        tr, fe, ini = t.get("train") or {}, t.get("feedback") or {}, t.get("init") or {}
        if chunks < last and isinstance(tr.get("train_s"), (int, float)) and tr["train_s"] > 0:
            chunks += 1
            steps += k
            secs += float(tr["train_s"])
            over.append(sum(float(tr.get(x, 0) or 0) for x in
                            ("unroll_s", "evaluate_s", "shaping_in_force_s", "store_summary_s", "progress_writes_s")))
        if len(fb) < last and isinstance(fe.get("feedback_s"), (int, float)):
            fb.append(float(fe["feedback_s"]) + float(fe.get("shaping_preview_s", 0) or 0))
        if index == 1 and len(start) < last and isinstance(ini.get("buffer0_s"), (int, float)):
            start.append(float(ini["buffer0_s"]) + float(ini.get("baselines_s", 0) or 0))
    mean = lambda xs: sum(xs) / len(xs) if xs else None  # noqa: E731
    return Speed(chunks, steps / secs if secs > 0 else None, mean(over), mean(fb), mean(start))
