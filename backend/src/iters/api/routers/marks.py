"""Marks: add, list, edit and remove marked step ranges with explanations (rules of the game)."""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import partial
from typing import Annotated, Any, Callable, TypeVar

import anyio

from fastapi import APIRouter, Header, Response
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from iters.api.catalog import TaskCatalog
from iters.api.checks import MarkedSteps, RuleCheckCache, marked_steps, rule_problem
from iters.api.deps import AppState, CurrentUser, DbSession, ReadSession, State, UserDep
from iters.api.errors import conflict, invalid, not_found, responses
from iters.api.routers.common import IterIndex, ObjId, RunId, mark_out, owned_iteration
from iters.api.schemas import MarkIn, MarkList, MarkOut, MarkPatch
from iters.core.explanations import explanation_to_dict
from iters.core.spec import TaskSpec
from iters.store import marks as marks_repo
from iters.store.models import RUN_TERMINAL, Iteration, Mark, Run, TrajectoryRow

router = APIRouter(tags=["marks"])
T = TypeVar("T")


def catalog_features(catalog: TaskCatalog) -> frozenset[str]:
    """The feature names of every environment the API offers (the schema's pattern for a feature name)."""
    return frozenset(name for t in catalog.list_tasks() for name in t.feature_names)


def check_explanation(task: TaskSpec | None, explanation: dict[str, Any], catalog: TaskCatalog) -> None:
    """A feature explanation names features of the run's environment; a rule parses against its fields.

    What the schema allows but the run's environment refuses (a kind it does not take, a feature of another
    environment of ``catalog``) is a 409; a name no environment has breaks the schema (422)."""
    kind = explanation["kind"]
    if task is None:
        return
    if kind not in task.explanation_kinds:
        raise conflict(f"environment {task.name!r} does not take {kind!r} explanations; "
                       f"use one of: {', '.join(task.explanation_kinds)}", field="explanation.kind")
    if kind == "feature":
        unknown = [f for f in explanation["features"] if f not in task.feature_names]
        if unknown:
            detail = (f"unknown feature(s) {', '.join(map(repr, unknown))} for {task.name!r}; "
                      f"known features: {', '.join(task.feature_names)}")
            offered = catalog_features(catalog)  # only on this error path: listing the tasks copies each
            error = conflict if all(f in offered for f in unknown) else invalid
            raise error(detail, field="explanation.features")
    elif kind == "rule":
        from iters.core.rules import RuleError, parse_rule

        try:
            parse_rule(explanation["rule"], task.feature_names, task.actions)
        except RuleError as exc:
            raise invalid(f"the rule does not parse: {exc}", field="explanation.rule",
                          location={"line": exc.line, "column": exc.column, "pos": exc.pos}) from None


@dataclass(frozen=True)
class RunRef:
    id: int
    status: str
    l: int  # noqa: E741
    env: str


@dataclass(frozen=True)
class IterRef:
    id: int
    status: str
    index: int


@dataclass(frozen=True)
class TrajectoryRef:
    id: int
    rank: int
    length: int


def check_range(run: Run | RunRef, traj: TrajectoryRef, start: int, end: int) -> None:
    """The range lies inside the trajectory and spans at most l steps."""
    if traj.length < 1:
        raise invalid(f"trajectory {traj.id} has no steps to mark", field="trajectory_id")
    if end < start:
        raise invalid(f"end_step ({end}) is before start_step ({start}); steps are inclusive", field="end_step")
    if end > traj.length - 1:
        raise invalid(f"end_step {end} is outside trajectory {traj.id}: its steps are 0..{traj.length - 1}",
                      field="end_step")
    span = end - start + 1
    if span > run.l:
        raise invalid(f"the range {start}..{end} spans {span} steps; this run allows at most l={run.l}. "
                      f"Mark at most {run.l} consecutive steps", field="end_step")


def _require_open(run: Run | RunRef, it: Iteration | IterRef) -> None:
    """Marks change only while the iteration awaits feedback and the run goes on (409 otherwise)."""
    if run.status in RUN_TERMINAL:
        raise conflict(f"run {run.id} is {run.status}; marks can no longer change")
    if it.status != "awaiting_feedback":
        raise conflict(f"iteration {it.index} is {it.status}; marks can only change while it awaits feedback")


def _trajectory(session: Session, it: Iteration | IterRef, trajectory_id: int) -> TrajectoryRef:
    """Id, rank and length of one of the iteration's trajectories (its steps are not loaded)."""
    row = session.execute(
        select(TrajectoryRow.id, TrajectoryRow.rank, TrajectoryRow.length)
        .where(TrajectoryRow.id == trajectory_id, TrajectoryRow.iteration_id == it.id)
    ).first()
    if row is None:
        ids = ", ".join(str(i) for i in session.scalars(
            select(TrajectoryRow.id).where(TrajectoryRow.iteration_id == it.id).order_by(TrajectoryRow.rank))) or "none"
        raise invalid(f"trajectory {trajectory_id} is not one of iteration {it.index}'s trajectories "
                      f"(ids: {ids})", field="trajectory_id")
    return TrajectoryRef(int(row[0]), int(row[1]), int(row[2]))


def check_rule_holds(session: Session, task: TaskSpec | None, rule_scope: str | None, l: int,  # noqa: E741
                     trajectory_id: int, start: int, end: int, explanation: dict[str, Any],
                     cache: RuleCheckCache) -> None:
    """A rule explanation must be one the worker can learn from on these steps, in the run's rule scope
    (``rule_scope``: its params' ``rule_scope``, None for the environment's; 422 saying why not). ``cache``
    keeps the rebuilt trajectory and codec for the next mark."""
    if task is None or explanation.get("kind") != "rule":
        return

    def load() -> MarkedSteps | None:  # None: gone since it was checked, or not rebuildable (never changes)
        row = session.execute(select(TrajectoryRow.steps, TrajectoryRow.final)
                              .where(TrajectoryRow.id == trajectory_id)).first()
        return None if row is None else marked_steps(task, trajectory_id, row[0] or [], row[1] or {})

    traj = cache.steps(trajectory_id, load)
    if traj is None:  # the worker decides
        return
    problem = rule_problem(task, cache.codec(task, l), traj, trajectory_id, start, end, explanation["rule"],
                           rule_scope)
    if problem is not None:
        raise invalid(problem, field="explanation.rule")


def _body_digest(body: MarkIn) -> str:
    return hashlib.sha256(json.dumps(body.model_dump(mode="json"), sort_keys=True,
                                     separators=(",", ":")).encode()).hexdigest()


@router.get("/runs/{run_id}/iterations/{index}/marks", response_model=MarkList, responses=responses())
def list_marks(run_id: RunId, index: IterIndex, session: ReadSession, user: UserDep) -> MarkList:
    _, it = owned_iteration(session, run_id, index, user.id)
    items = [mark_out(session, m, index, rank, author)
             for m, rank, author in marks_repo.list_marks_with_authors(session, it.id)]
    return MarkList(items=items, total=len(items))


# Typed ``str`` (not ``str | None``): the schema of a header that may be left out is a plain string.
IdempotencyKey = Annotated[str, Header(
    alias="Idempotency-Key", min_length=1, max_length=200, pattern=r"^[\x21-\x7e]+$",
    description="any unique string of printable ASCII (e.g. a UUID): sending the same request with the same "
                "key again returns the mark it made instead of adding another (a retry after a lost answer)")]


@router.post("/runs/{run_id}/iterations/{index}/marks", response_model=MarkOut, status_code=201,
             responses=responses(409))
async def add_mark(run_id: RunId, index: IterIndex, body: MarkIn, state: State,
                   session: DbSession, user: UserDep, response: Response,
                   idempotency_key: IdempotencyKey = None) -> MarkOut:  # type: ignore[assignment]
    """Mark steps start_step..end_step (inclusive, at most l) of one trajectory and explain why.

    A rule explanation must hold on the marked steps (checked as the worker will). With an
    ``Idempotency-Key``, a repeat of the request answers the mark it made (as it is now), also after
    the submit; the same key with another body is a 422.
    """
    return await _in_mark_writer(state, _add_mark, run_id, index, body, state, session, user, response,
                                 idempotency_key)


async def _in_mark_writer(state: AppState, fn: Callable[..., T], *args: Any) -> T:
    """Run a mark write in one of the process's few mark-writing threads, first come first served."""
    return await anyio.to_thread.run_sync(partial(fn, *args), limiter=state.mark_writers())


def _add_mark(run_id: int, index: int, body: MarkIn, state: AppState, session: Session, user: CurrentUser,
              response: Response, idempotency_key: str | None) -> MarkOut:
    # A rule explanation is checked against what does not change while the run lives (its environment and
    # l, the trajectory's steps) in a read session first, so that the write transaction (SQLite's one
    # writer, the iteration's row lock on PostgreSQL) never waits for the rule's evaluation; it holds
    # only what can change under it (the statuses, the mark count, the idempotency key) and the insert.
    # The other checks take microseconds and run once, under the lock.
    digest = _body_digest(body) if idempotency_key is not None else None
    limit = state.settings.max_marks_per_iteration
    checked: tuple[TrajectoryRef, dict[str, Any]] | None = None
    if body.explanation.kind == "rule":
        with state.read_sessions() as reads:  # ends before the write transaction begins
            pre = marks_repo.mark_context(reads, run_id, user.id, index, body.trajectory_id, lock=False)
            if pre is None:
                owned_iteration(reads, run_id, index, user.id)
                raise not_found(f"iteration {index} of run {run_id}")  # pragma: no cover - raised above
            replay = _open_for_a_mark(reads, pre, index, limit, idempotency_key, digest, response)
            if replay is not None:
                return replay
            checked = _checked_mark(state, reads, pre, index, body)
    ctx = marks_repo.mark_context(session, run_id, user.id, index, body.trajectory_id)
    if ctx is None:  # not theirs, or missing (or the run was deleted since the read)
        owned_iteration(session, run_id, index, user.id)
        raise not_found(f"iteration {index} of run {run_id}")  # pragma: no cover - raised above
    replay = _open_for_a_mark(session, ctx, index, limit, idempotency_key, digest, response)
    if replay is not None:
        return replay
    traj, explanation = checked or _checked_mark(state, session, ctx, index, body)
    it = IterRef(ctx.iteration_id, ctx.iteration_status, index)
    try:
        mark_id, created, updated = marks_repo.insert_mark(
            session, iteration_id=it.id, trajectory_id=traj.id, start_step=body.start_step,
            end_step=body.end_step, explanation=explanation, author_id=user.id,
            idempotency_key=idempotency_key, idempotency_hash=digest)
        session.commit()
    except IntegrityError:
        session.rollback()
        if idempotency_key is not None:  # the same key sent twice at once: the other request stored it
            replay = _replay(session, it, index, idempotency_key, digest, response)
            if replay is not None:
                return replay
        raise
    return MarkOut(id=mark_id, iteration=index, trajectory_id=traj.id, trajectory_rank=traj.rank,
                   start_step=body.start_step, end_step=body.end_step, explanation=explanation,
                   author=user.name, created_at=created, updated_at=updated)


def _open_for_a_mark(session: Session, ctx: marks_repo.MarkContext, index: int, limit: int, key: str | None,
                     digest: str | None, response: Response) -> MarkOut | None:
    """The mark an earlier request with this Idempotency-Key made, or None once the iteration is seen to
    take another mark (409 if it is closed or full)."""
    it = IterRef(ctx.iteration_id, ctx.iteration_status, index)
    if key is not None:
        replay = _replay(session, it, index, key, digest, response)
        if replay is not None:
            return replay
    _require_open(RunRef(ctx.run_id, ctx.run_status, ctx.l, ctx.env), it)
    if ctx.marks >= limit:
        raise conflict(f"iteration {index} already has {ctx.marks} marks, and one iteration takes at most "
                       f"{limit}: edit or delete marks, or submit the feedback")
    return None


def _checked_mark(state: AppState, session: Session, ctx: marks_repo.MarkContext, index: int,
                  body: MarkIn) -> tuple[TrajectoryRef, dict[str, Any]]:
    """The trajectory a new mark is on and its explanation, after the checks of its range and explanation
    (422 or 409 saying what to fix)."""
    run = RunRef(ctx.run_id, ctx.run_status, ctx.l, ctx.env)
    if ctx.trajectory_id is None:
        _trajectory(session, IterRef(ctx.iteration_id, ctx.iteration_status, index), body.trajectory_id)
    traj = TrajectoryRef(ctx.trajectory_id, int(ctx.trajectory_rank), int(ctx.trajectory_length))
    check_range(run, traj, body.start_step, body.end_step)
    explanation = explanation_to_dict(body.explanation)
    task = state.catalog.get_task(run.env)
    check_explanation(task, explanation, state.catalog)
    check_rule_holds(session, task, ctx.rule_scope, run.l, traj.id, body.start_step, body.end_step, explanation,
                     state.rule_checks)
    return traj, explanation


def _replay(session: Session, it: IterRef, index: int, key: str, digest: str | None,
            response: Response) -> MarkOut | None:
    """The mark an earlier request with this Idempotency-Key made (422 if its body differed), or None."""
    earlier = marks_repo.mark_by_idempotency_key(session, it.id, key)
    if earlier is None:
        return None
    if earlier.idempotency_hash != digest:
        raise invalid(f"Idempotency-Key {key!r} was already used for another request (it made mark {earlier.id}); "
                      "send a new key with a new mark", field="Idempotency-Key")
    response.headers["Idempotent-Replayed"] = "true"
    return mark_out(session, earlier, index)


@router.patch("/runs/{run_id}/iterations/{index}/marks/{mark_id:int}", response_model=MarkOut,
              responses=responses(409))
async def edit_mark(run_id: RunId, index: IterIndex, mark_id: ObjId, body: MarkPatch, state: State,
                    session: DbSession, user: UserDep) -> MarkOut:
    """Change a mark's trajectory, range or explanation while the iteration awaits feedback."""
    return await _in_mark_writer(state, _edit_mark, run_id, index, mark_id, body, state, session, user)


def _edit_mark(run_id: int, index: int, mark_id: int, body: MarkPatch, state: AppState, session: Session,
               user: CurrentUser) -> MarkOut:
    run, it = owned_iteration(session, run_id, index, user.id, lock=True)
    mark = marks_repo.get_mark(session, it.id, mark_id)
    if mark is None:
        raise not_found(f"mark {mark_id} of iteration {index}")
    _require_open(run, it)
    traj = _trajectory(session, it, mark.trajectory_id if body.trajectory_id is None else body.trajectory_id)
    start = mark.start_step if body.start_step is None else body.start_step
    end = mark.end_step if body.end_step is None else body.end_step
    check_range(run, traj, start, end)
    explanation = mark.explanation if body.explanation is None else explanation_to_dict(body.explanation)
    task = state.catalog.get_task(run.env)
    check_explanation(task, explanation, state.catalog)
    check_rule_holds(session, task, (run.params or {}).get("rule_scope"), run.l, traj.id, start, end, explanation,
                     state.rule_checks)
    mark.trajectory_id, mark.start_step, mark.end_step, mark.explanation = traj.id, start, end, explanation
    mark.status, mark.reason = "pending", None  # an edited mark is checked afresh
    session.flush()
    out = mark_out(session, mark, index, traj.rank)
    session.commit()
    return out


@router.delete("/runs/{run_id}/iterations/{index}/marks/{mark_id:int}", status_code=204,
               responses=responses(409))
async def delete_mark(run_id: RunId, index: IterIndex, mark_id: ObjId, state: State, session: DbSession,
                      user: UserDep) -> Response:
    """Remove a mark while the iteration awaits feedback."""
    return await _in_mark_writer(state, _delete_mark, run_id, index, mark_id, session, user)


def _delete_mark(run_id: int, index: int, mark_id: int, session: Session, user: CurrentUser) -> Response:
    run, it = owned_iteration(session, run_id, index, user.id, lock=True)
    mark = marks_repo.get_mark(session, it.id, mark_id)
    if mark is None:
        raise not_found(f"mark {mark_id} of iteration {index}")
    _require_open(run, it)
    marks_repo.delete_mark(session, mark)
    session.commit()
    return Response(status_code=204)
