"""Marks: inclusive step ranges of a summary trajectory with an explanation.

The API checks the rules of the game before calling these, under a row lock on the iteration
(``iters.api.routers.common``), so a mark is never added after the worker has read the marks.
"""
from __future__ import annotations

from datetime import datetime
from typing import Any, NamedTuple

from sqlalchemy import and_, bindparam, func, insert, select
from sqlalchemy.orm import Session

from iters.store.models import Iteration, Mark, Run, TrajectoryRow, User


class MarkContext(NamedTuple):
    """What adding a mark checks, read in one query: the run, its iteration, the named trajectory if it
    belongs to that iteration (else None) and the iteration's number of marks."""

    run_id: int
    run_status: str
    l: int  # noqa: E741
    env: str
    iteration_id: int
    iteration_status: str
    trajectory_id: int | None
    trajectory_rank: int | None
    trajectory_length: int | None
    marks: int
    rule_scope: str | None  # the run's params' rule_scope (None: the environment's)


# Built once (the API's hot path); the locking form row-locks the iteration against a concurrent submit.
_MARK_COUNT = (select(func.count()).select_from(Mark).where(Mark.iteration_id == Iteration.id)
               .correlate(Iteration).scalar_subquery())
_MARK_CONTEXT_READ = (
    select(Run.id.label("run_id"), Run.status.label("run_status"), Run.l, Run.env,
           Iteration.id.label("iteration_id"), Iteration.status.label("iteration_status"),
           TrajectoryRow.id.label("trajectory_id"), TrajectoryRow.rank.label("trajectory_rank"),
           TrajectoryRow.length.label("trajectory_length"), _MARK_COUNT.label("marks"),
           Run.params["rule_scope"].as_string().label("rule_scope"))
    .join(Iteration, Iteration.run_id == Run.id)
    .outerjoin(TrajectoryRow, and_(TrajectoryRow.iteration_id == Iteration.id,
                                   TrajectoryRow.id == bindparam("trajectory_id")))
    .where(Run.id == bindparam("run_id"), Run.owner_id == bindparam("owner_id"),
           Iteration.index == bindparam("index"))
)
_MARK_CONTEXT = _MARK_CONTEXT_READ.with_for_update(of=Iteration)
_MARK_INSERT = insert(Mark).returning(Mark.id, Mark.created_at, Mark.updated_at)


def mark_context(session: Session, run_id: int, owner_id: int, index: int, trajectory_id: int,
                 lock: bool = True) -> MarkContext | None:
    """The :class:`MarkContext` of a mark on ``owner_id``'s run ``run_id``, iteration ``index`` (None if
    there is no such iteration of theirs); ``lock``: the iteration row stays locked until the transaction
    ends (``False`` for a read-only session)."""
    row = session.connection().execute(_MARK_CONTEXT if lock else _MARK_CONTEXT_READ, {
        "run_id": run_id, "owner_id": owner_id, "index": index, "trajectory_id": trajectory_id}).first()
    return None if row is None else MarkContext(**row._mapping)


def insert_mark(session: Session, *, iteration_id: int, trajectory_id: int, start_step: int, end_step: int,
                explanation: dict[str, Any], author_id: int | None, idempotency_key: str | None = None,
                idempotency_hash: str | None = None) -> tuple[int, datetime, datetime]:
    """Insert a mark (already validated) with one INSERT ... RETURNING: its id, created_at, updated_at."""
    mark_id, created, updated = session.connection().execute(_MARK_INSERT, {
        "iteration_id": iteration_id, "trajectory_id": trajectory_id, "start_step": start_step,
        "end_step": end_step, "explanation": explanation, "author_id": author_id,
        "idempotency_key": idempotency_key, "idempotency_hash": idempotency_hash}).one()
    return int(mark_id), created, updated


def add_mark(
    session: Session,
    iteration_id: int,
    trajectory_id: int,
    start_step: int,
    end_step: int,
    explanation: dict[str, Any],
    author_id: int | None,
) -> Mark:
    """Insert a mark (already validated)."""
    mark = Mark(iteration_id=iteration_id, trajectory_id=trajectory_id, start_step=start_step,
                end_step=end_step, explanation=explanation, author_id=author_id)
    session.add(mark)
    session.flush()
    return mark


def get_mark(session: Session, iteration_id: int, mark_id: int) -> Mark | None:
    """A mark of this iteration, or None."""
    mark = session.get(Mark, mark_id)
    if mark is None or mark.iteration_id != iteration_id:
        return None
    return mark


def list_marks(session: Session, iteration_id: int) -> list[Mark]:
    """The marks of an iteration, oldest first."""
    return list(session.scalars(select(Mark).where(Mark.iteration_id == iteration_id).order_by(Mark.id)))


def list_marks_with_authors(session: Session, iteration_id: int) -> list[tuple[Mark, int, str | None]]:
    """The marks of an iteration, oldest first, each with its trajectory's rank and its author's name
    (one query, however many marks and authors)."""
    rows = session.execute(
        select(Mark, TrajectoryRow.rank, User.name)
        .join(TrajectoryRow, Mark.trajectory_id == TrajectoryRow.id)
        .outerjoin(User, Mark.author_id == User.id)
        .where(Mark.iteration_id == iteration_id)
        .order_by(Mark.id)
    ).all()
    return [(m, int(r), name) for m, r, name in rows]


def mark_by_idempotency_key(session: Session, iteration_id: int, key: str) -> Mark | None:
    """The iteration's mark made by the POST with this ``Idempotency-Key``, or None."""
    return session.scalars(
        select(Mark).where(Mark.iteration_id == iteration_id, Mark.idempotency_key == key)
    ).first()


def count_marks(session: Session, iteration_id: int) -> int:
    """How many marks the iteration has."""
    return int(session.scalar(select(func.count()).select_from(Mark).where(Mark.iteration_id == iteration_id)) or 0)


def authored_marks_of_run(session: Session, run_id: int) -> list[tuple[Mark, int, int, str | None]]:
    """Every mark of a run with its iteration index, trajectory rank and author name, for export."""
    rows = session.execute(
        select(Mark, Iteration.index, TrajectoryRow.rank, User.name)
        .join(Iteration, Mark.iteration_id == Iteration.id)
        .join(TrajectoryRow, Mark.trajectory_id == TrajectoryRow.id)
        .outerjoin(User, Mark.author_id == User.id)
        .where(Iteration.run_id == run_id)
        .order_by(Iteration.index, Mark.id)
    ).all()
    return [(m, int(i), int(r), name) for m, i, r, name in rows]


def marks_of_run(session: Session, run_id: int) -> list[tuple[Mark, int, int]]:
    """Every mark of a run with its iteration index and trajectory rank, for export."""
    rows = session.execute(
        select(Mark, Iteration.index, TrajectoryRow.rank)
        .join(Iteration, Mark.iteration_id == Iteration.id)
        .join(TrajectoryRow, Mark.trajectory_id == TrajectoryRow.id)
        .where(Iteration.run_id == run_id)
        .order_by(Iteration.index, Mark.id)
    ).all()
    return [(m, int(i), int(r)) for m, i, r in rows]


def delete_mark(session: Session, mark: Mark) -> None:
    """Remove a mark."""
    session.delete(mark)
    session.flush()
