"""Iterations as the worker drives them: progress, summary, metrics, status (claims: :mod:`iters.store.claims`).

Worker-facing functions commit by default (``commit=True``) so that a claim or a progress update is
visible to other processes at once; call them with a short-lived session.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, selectinload

from iters.store import claims
from iters.store.models import (
    ITERATION_STATUSES,
    MARK_STATUSES,
    RUN_TERMINAL,
    Iteration,
    Mark,
    Run,
    TrajectoryRow,
    utcnow,
)

def get_iteration(session: Session, run_id: int, index: int) -> Iteration | None:
    """The iteration ``index`` (1-based) of a run, or None."""
    return session.scalars(
        select(Iteration).where(Iteration.run_id == run_id, Iteration.index == index)
    ).first()


def list_iterations(session: Session, run_id: int) -> list[Iteration]:
    """All iterations of a run in order."""
    return list(
        session.scalars(select(Iteration).where(Iteration.run_id == run_id).order_by(Iteration.index))
    )


def ensure_iteration(session: Session, run_id: int, index: int, commit: bool = True) -> Iteration:
    """Get or create iteration ``index`` (status ``training``); safe when two processes race.

    Raises ``LookupError`` if the run does not exist (e.g. it was deleted meanwhile).
    """
    it = get_iteration(session, run_id, index)
    if it is None:
        try:
            with session.begin_nested():
                it = Iteration(run_id=run_id, index=index, status="training")
                session.add(it)
        except IntegrityError:
            it = get_iteration(session, run_id, index)
            if it is None:  # not a racing insert: the run's foreign key failed
                raise LookupError(f"run {run_id} does not exist") from None
    if commit:
        session.commit()
    return it


def set_progress(
    session: Session,
    run_id: int,
    index: int,
    progress: float,
    steps_done: int | None = None,
    worker_id: str | None = None,
) -> bool:
    """Record training progress (0..1, clipped) and refresh the heartbeat. Commits.

    With ``worker_id``, only the claim holder may write (False if the claim was lost).
    """
    now = utcnow()
    values: dict[str, Any] = {"progress": min(1.0, max(0.0, float(progress))), "updated_at": now}
    if steps_done is not None:
        values["steps_done"] = int(steps_done)
    cond = [Iteration.run_id == run_id, Iteration.index == index]
    if worker_id is not None:
        cond.append(Iteration.claimed_by == worker_id)
        values["heartbeat_at"] = now
    res = session.execute(
        update(Iteration).where(*cond).values(**values).execution_options(synchronize_session=False)
    )
    session.commit()
    return res.rowcount == 1


def set_iteration_status(
    session: Session, run_id: int, index: int, status: str, error: str | None = None, commit: bool = True
) -> Iteration:
    """Set an iteration's status and keep its run in step.

    ``training``/``shaping`` -> run ``running``; ``awaiting_feedback`` -> run ``awaiting_feedback``;
    ``failed`` -> run ``failed`` with ``error``. A stopped/done/failed run keeps its status. The run's
    ``current_iteration`` becomes at least ``index``. Creates the iteration if missing.
    """
    if status not in ITERATION_STATUSES:
        raise ValueError(f"unknown iteration status {status!r}; expected one of {ITERATION_STATUSES}")
    it = ensure_iteration(session, run_id, index, commit=False)
    it.status = status
    if status == "awaiting_feedback":
        it.progress = 1.0
    if error is not None:
        it.last_error = error[:10_000]
    run = session.get(Run, run_id)
    if run is not None:
        run.current_iteration = max(run.current_iteration, index)
        if run.status not in RUN_TERMINAL:
            run_status = {"training": "running", "shaping": "running",
                          "awaiting_feedback": "awaiting_feedback", "failed": "failed"}.get(status)
            if run_status:
                run.status = run_status
            if status == "failed" and error is not None:
                run.error = error[:10_000]
        run.updated_at = utcnow()
    session.flush()
    if commit:
        session.commit()
    return it


def record_metrics(
    session: Session,
    run_id: int,
    index: int,
    metrics: dict[str, Any] | None = None,
    timings: dict[str, Any] | None = None,
    commit: bool = True,
) -> Iteration:
    """Merge ``metrics`` (env_return, true_return, task metrics, marks, rs stats...) and ``timings``."""
    it = ensure_iteration(session, run_id, index, commit=False)
    if metrics:
        it.metrics = {**(it.metrics or {}), **_jsonable(metrics)}
    if timings:
        it.timings = {**(it.timings or {}), **_jsonable(timings)}
    session.flush()
    if commit:
        session.commit()
    return it


def _num(x: Any) -> float | None:
    """A finite float or None (NaN/inf are not valid JSON)."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats to plain JSON values."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy array or scalar
        return _jsonable(obj.tolist())
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def trajectory_record(
    traj: Any,
    feature_names: Sequence[str],
    action_names: Sequence[str],
    shaping: Sequence[float] | None = None,
) -> dict[str, Any]:
    """Convert a core ``Trajectory`` (numpy arrays) into the stored row fields.

    ``steps[t]``: features of state t, action, action_name, env/true/train reward, shaping, frame t;
    ``final``: features and frame of the state after the last action.
    """
    states = traj.states
    actions = [int(a) for a in traj.actions]
    T = len(actions)
    frames = list(traj.frames or [])
    env_r = [float(x) for x in traj.env_rewards]
    true_r = [_num(x) for x in traj.true_rewards] if traj.true_rewards is not None else [None] * T
    train_r = [float(x) for x in traj.train_rewards] if traj.train_rewards is not None else env_r

    def feats(row: Any) -> dict[str, float | None]:
        return {name: _num(v) for name, v in zip(feature_names, row)}

    steps = []
    for t in range(T):
        a = actions[t]
        steps.append({
            "t": t,
            "features": feats(states[t]),
            "action": a,
            "action_name": action_names[a] if 0 <= a < len(action_names) else str(a),
            "env_reward": _num(env_r[t]),
            "true_reward": true_r[t],
            "train_reward": _num(train_r[t]),
            "shaping": _num(shaping[t]) if shaping is not None and t < len(shaping) else None,
            "shaping_before": None,
            "frame": _jsonable(frames[t]) if t < len(frames) else None,
        })
    final = {
        "features": feats(states[T]) if len(states) > T else None,
        "frame": _jsonable(frames[T]) if len(frames) > T else None,
    }
    trues = [x for x in true_r if x is not None]
    metrics = _jsonable(traj.info.get("metrics", {})) if isinstance(getattr(traj, "info", None), dict) else {}
    return {
        "env_return": _num(sum(env_r)),
        "true_return": _num(sum(trues)) if trues else None,
        "train_return": _num(sum(train_r)),
        "length": T,
        "steps": steps,
        "final": final,
        "metrics": metrics,
    }


def save_summary(
    session: Session,
    run_id: int,
    index: int,
    trajectories: Sequence[Any],
    feature_names: Sequence[str] | None = None,
    action_names: Sequence[str] | None = None,
    metrics: Sequence[dict[str, Any]] | None = None,
    commit: bool = True,
) -> list[TrajectoryRow]:
    """Store the iteration's top-m summary; ``trajectories[0]`` gets rank 0 (the best).

    Items are core ``Trajectory`` objects (then ``feature_names``/``action_names`` are needed, taken
    from the task registry when omitted) or dicts as made by :func:`trajectory_record`.
    Idempotent: rows are updated in place by rank (marks keep pointing at them), extra old ranks
    without marks are removed. ``metrics[i]`` (optional) are per-trajectory task metrics.
    """
    run = session.get(Run, run_id)
    if run is None:
        raise LookupError(f"run {run_id} does not exist")
    if trajectories and not isinstance(trajectories[0], dict) and (feature_names is None or action_names is None):
        from iters.core.envs.registry import get_task  # numpy-only; lazy to keep the store light

        task = get_task(run.env)
        feature_names = feature_names or task.feature_names
        action_names = action_names or task.actions
    it = ensure_iteration(session, run_id, index, commit=False)
    existing = {row.rank: row for row in session.scalars(
        select(TrajectoryRow).where(TrajectoryRow.iteration_id == it.id))}
    rows = []
    for rank, traj in enumerate(trajectories):
        rec = _jsonable(traj) if isinstance(traj, dict) else trajectory_record(traj, feature_names or (), action_names or ())
        if metrics is not None and rank < len(metrics):
            rec = {**rec, "metrics": _jsonable(metrics[rank])}
        row = existing.pop(rank, None)
        if row is None:
            row = TrajectoryRow(iteration_id=it.id, rank=rank)
            session.add(row)
        for key in ("env_return", "true_return", "train_return", "length", "steps", "final", "metrics"):
            if key in rec:
                setattr(row, key, rec[key])
        rows.append(row)
    for row in existing.values():
        has_marks = session.scalar(select(func.count()).select_from(Mark).where(Mark.trajectory_id == row.id))
        if not has_marks:
            session.delete(row)
    it.summary_version = (it.summary_version or 0) + 1
    session.flush()
    if commit:
        session.commit()
    return rows


SHAPING_FIELDS = ("shaping", "shaping_before")


def set_trajectory_shaping(
    session: Session, run_id: int, index: int, rank: int, shaping: Sequence[float], commit: bool = True,
    field: str = "shaping",
) -> bool:
    """Store λ·R_s per step on one summary trajectory (once R_s exists): ``shaping`` under the R_s
    refitted from the iteration's feedback, ``shaping_before`` under the one the iteration trained with."""
    if field not in SHAPING_FIELDS:
        raise ValueError(f"unknown shaping field {field!r}")
    it = get_iteration(session, run_id, index)
    if it is None:
        return False
    row = session.scalars(
        select(TrajectoryRow).where(TrajectoryRow.iteration_id == it.id, TrajectoryRow.rank == rank)
    ).first()
    if row is None:
        return False
    steps = [dict(s) for s in row.steps]
    for t, s in enumerate(steps):
        s[field] = _num(shaping[t]) if t < len(shaping) else None
    row.steps = steps
    it.summary_version = (it.summary_version or 0) + 1
    session.flush()
    if commit:
        session.commit()
    return True


def trajectories_of(session: Session, iteration_id: int) -> list[TrajectoryRow]:
    """The stored summary trajectories of an iteration, by rank."""
    return list(session.scalars(
        select(TrajectoryRow).where(TrajectoryRow.iteration_id == iteration_id).order_by(TrajectoryRow.rank)
    ))


def marks_for_iteration(session: Session, run_id: int, index: int) -> list[Mark]:
    """The marks given on an iteration, oldest first, with ``mark.trajectory`` loaded (``.rank``)."""
    return list(session.scalars(
        select(Mark)
        .join(Iteration, Mark.iteration_id == Iteration.id)
        .where(Iteration.run_id == run_id, Iteration.index == index)
        .options(selectinload(Mark.trajectory))
        .order_by(Mark.id)
    ))


def usable_marks(session: Session, run_id: int, index: int) -> list[Mark]:
    """The marks the worker learns from: all of the iteration's marks except rejected ones, oldest first."""
    return [m for m in marks_for_iteration(session, run_id, index) if m.status != "rejected"]


def mark_spec(mark: Mark) -> Any:
    """A stored mark as core ``MarkSpec`` (trajectory = rank, explanation as core object)."""
    from iters.core.explanations import explanation_from_dict
    from iters.core.explanations import MarkSpec

    return MarkSpec(trajectory=mark.trajectory.rank, start_step=mark.start_step, end_step=mark.end_step,
                    explanation=explanation_from_dict(mark.explanation))


def mark_specs_for_iteration(session: Session, run_id: int, index: int) -> list[Any]:
    """The iteration's usable marks (:func:`usable_marks`) as core ``MarkSpec``."""
    return [mark_spec(m) for m in usable_marks(session, run_id, index)]


def set_mark_status(session: Session, mark_ids: Sequence[int], status: str, reasons: dict[int, str] | None = None,
                    commit: bool = True) -> None:
    """Set marks ``pending``/``applied``/``rejected``; a rejected mark gets its reason (else none)."""
    if status not in MARK_STATUSES:
        raise ValueError(f"unknown mark status {status!r}; expected one of {MARK_STATUSES}")
    for mark in session.scalars(select(Mark).where(Mark.id.in_(list(mark_ids)))):
        mark.status = status
        mark.reason = (reasons or {}).get(mark.id, "") if status == "rejected" else None
    session.flush()
    if commit:
        session.commit()


def note_enqueue_failed(session: Session, run_id: int, index: int) -> None:
    """A phase task for iteration ``index`` could not be sent (the broker was down): the worker's
    recovery sweep sends it as soon as it can (:func:`claims.note_enqueue_failed`). Commits."""
    claims.note_enqueue_failed(ensure_iteration(session, run_id, index, commit=False))
    session.commit()


def hand_back_feedback(session: Session, run_id: int, index: int, rejected: dict[int, str],
                       commit: bool = True) -> None:
    """The worker could not use some marks: each is ``rejected`` with its reason, and the iteration
    awaits feedback again (its run too, unless it was stopped meanwhile) with fresh feedback attempts."""
    set_mark_status(session, list(rejected), "rejected", rejected, commit=False)
    it = get_iteration(session, run_id, index)
    if it is not None:
        claims.restart_attempts(it, "feedback")
    set_iteration_status(session, run_id, index, "awaiting_feedback", commit=False)
    if commit:
        session.commit()


def begin_feedback(session: Session, run_id: int, index: int) -> bool:
    """Atomically move an iteration from ``awaiting_feedback`` to ``shaping`` (the submit).

    True only for the call that made the change, so a retried submit enqueues nothing. Commits.
    """
    now = utcnow()
    res = session.execute(
        update(Iteration)
        .where(Iteration.run_id == run_id, Iteration.index == index, Iteration.status == "awaiting_feedback")
        .values(status="shaping", submitted_at=now, updated_at=now)
        .execution_options(synchronize_session=False)
    )
    if res.rowcount == 1:
        session.execute(
            update(Run).where(Run.id == run_id, Run.status.not_in(RUN_TERMINAL))
            .values(status="running", updated_at=now).execution_options(synchronize_session=False)
        )
    session.commit()
    return res.rowcount == 1


def undo_begin_feedback(session: Session, run_id: int, index: int) -> None:
    """Revert :func:`begin_feedback` when the task could not be enqueued. Commits."""
    session.execute(
        update(Iteration)
        .where(Iteration.run_id == run_id, Iteration.index == index, Iteration.status == "shaping")
        .values(status="awaiting_feedback", submitted_at=None)
        .execution_options(synchronize_session=False)
    )
    session.execute(
        update(Run).where(Run.id == run_id, Run.status == "running")
        .values(status="awaiting_feedback").execution_options(synchronize_session=False)
    )
    session.commit()
