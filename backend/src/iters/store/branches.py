"""Branches of a run's feedback in the store: fork at an iteration, revert to one, the branch family.

A branch at iteration i holds copies of the parent's iterations 1..i: those before i as they are (done,
with their summaries and applied marks), i itself awaiting feedback with its summary and evaluation but
none of the parent's marks and nothing its feedback produced. Its files come from
:func:`iters.core.run_branch.copy_run_dir`; the caller moves them in the same step as it commits.
"""
from __future__ import annotations

from collections import deque
from datetime import timedelta
from typing import Literal

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from iters.store.models import Iteration, Mark, Run, TrajectoryRow, utcnow
from iters.store.runs import _live_claim

# the iteration a branch starts at must have its agent and summary: it awaits feedback or had it
BRANCHABLE_ITERATION = ("awaiting_feedback", "shaping", "done")
# a run goes back to an earlier iteration only while no worker works on it
REVERTIBLE_RUN = ("awaiting_feedback", "stopped", "done", "failed")
# what an iteration's feedback wrote into it, which its branches do not inherit
FEEDBACK_METRICS = ("feedback",)
FEEDBACK_STEP_FIELDS = ("shaping",)


class BranchRefused(Exception):
    """The branch cannot be made: ``reason`` is ``iteration`` (its state), ``run`` (the run's state) or
    ``claimed`` (a worker is still on it); ``str(exc)`` says what to do."""

    def __init__(self, reason: Literal["iteration", "run", "claimed"], message: str) -> None:
        super().__init__(message)
        self.reason = reason


def _iterations(session: Session, run_id: int) -> list[Iteration]:
    return list(session.scalars(select(Iteration).where(Iteration.run_id == run_id).order_by(Iteration.index)))


def check_branch_point(session: Session, run: Run, index: int) -> Iteration:
    """The iteration a branch of ``run`` at ``index`` starts from, or :class:`BranchRefused`."""
    it = session.scalar(select(Iteration).where(Iteration.run_id == run.id, Iteration.index == index))
    if it is None:
        last = run.current_iteration
        raise BranchRefused("iteration", f"run {run.id} has no iteration {index} (its latest is {last})")
    if it.status not in BRANCHABLE_ITERATION:
        raise BranchRefused("iteration", f"iteration {index} is {it.status}; a branch starts at an iteration "
                                         "whose agent is trained (awaiting feedback or done)")
    return it


def _copy_iteration(session: Session, src: Iteration, dst_run: Run, branch_point: bool) -> Iteration:
    timings = dict(src.timings or {})
    metrics = dict(src.metrics or {})
    done = list(src.phases_done or [])
    if branch_point:
        done = [p for p in done if p != "feedback"]
        metrics = {k: v for k, v in metrics.items() if k not in FEEDBACK_METRICS}
    it = Iteration(run_id=dst_run.id, index=src.index, status="awaiting_feedback" if branch_point else src.status,
                   progress=src.progress, steps_done=src.steps_done, metrics=metrics, timings=timings, phases_done=done,
                   summary_version=src.summary_version, attempts=0,
                   submitted_at=None if branch_point else src.submitted_at)
    session.add(it)
    session.flush()
    rows: dict[int, int] = {}
    for row in session.scalars(select(TrajectoryRow).where(TrajectoryRow.iteration_id == src.id)):
        steps = row.steps
        if branch_point:
            steps = [{k: v for k, v in s.items() if k not in FEEDBACK_STEP_FIELDS} for s in row.steps]
        copy = TrajectoryRow(iteration_id=it.id, rank=row.rank, env_return=row.env_return,
                             true_return=row.true_return, train_return=row.train_return, length=row.length,
                             steps=steps, final=row.final, metrics=row.metrics)
        session.add(copy)
        session.flush()
        rows[row.id] = copy.id
    if not branch_point:
        for mk in session.scalars(select(Mark).where(Mark.iteration_id == src.id).order_by(Mark.id)):
            session.add(Mark(iteration_id=it.id, trajectory_id=rows[mk.trajectory_id], start_step=mk.start_step,
                             end_step=mk.end_step, explanation=mk.explanation, author_id=mk.author_id,
                             status=mk.status, reason=mk.reason, created_at=mk.created_at))
    return it


def copy_history(session: Session, src_run_id: int, dst: Run, index: int) -> None:
    """Copy iterations 1..index of ``src_run_id`` into ``dst``; ``index`` becomes its branch point."""
    for it in _iterations(session, src_run_id):
        if it.index <= index:
            _copy_iteration(session, it, dst, branch_point=it.index == index)
    dst.current_iteration = index
    dst.status = "awaiting_feedback"
    dst.error = None
    session.flush()


def _new_branch(session: Session, parent: Run, index: int, kind: str, name: str) -> Run:
    run = Run(owner_id=parent.owner_id, name=name[:200], env=parent.env, env_kwargs=parent.env_kwargs,
              k=parent.k, n=parent.n, m=parent.m, l=parent.l, p=parent.p, lmbda=parent.lmbda, dqn=parent.dqn,
              seed=parent.seed, auto=False, simulated_user=parent.simulated_user,
              evaluate_baselines=parent.evaluate_baselines, params=dict(parent.params or {}),
              status="queued", current_iteration=0, parent_run_id=parent.id, forked_from_iteration=index,
              branch_kind=kind)
    session.add(run)
    session.flush()
    return run


def _label(run: Run) -> str:
    return run.name or f"run {run.id}"


def fork(session: Session, parent: Run, index: int) -> Run:
    """A new run sharing ``parent``'s history up to ``index``, awaiting its own feedback there (not
    committed; its files are the caller's to copy). The fork is answered by a person (``auto`` off)."""
    check_branch_point(session, parent, index)
    run = _new_branch(session, parent, index, "fork", f"{_label(parent)} · fork at {index}")
    copy_history(session, parent.id, run, index)
    return run


def revert(session: Session, run: Run, index: int, *, stale_after_s: float) -> Run:
    """Take ``run`` back to ``index`` (awaiting new feedback there); its iterations as they were, later
    ones included, move to a new branch run, which is returned (not committed; the caller moves the run's
    directory to the branch's and copies it back up to ``index``). Branches forked from ``run`` after
    ``index`` follow the history they share to the new branch."""
    if run.status not in REVERTIBLE_RUN:
        raise BranchRefused("run", f"run {run.id} is {run.status}; stop it first (POST /runs/{run.id}/stop), "
                                   "then revert it")
    if session.scalar(select(_live_claim(run.id, utcnow() - timedelta(seconds=stale_after_s)))):
        raise BranchRefused("claimed", f"a worker is still ending run {run.id}'s current phase; retry in a few "
                                       "seconds")
    point = check_branch_point(session, run, index)
    rows = _iterations(session, run.id)
    if rows[-1].index == index and point.status == "awaiting_feedback":
        raise BranchRefused("iteration", f"run {run.id} already awaits feedback on iteration {index}")
    kept = _new_branch(session, run, index, "revert", f"{_label(run)} · before the revert to {index}")
    kept.auto, kept.status, kept.error = run.auto, run.status, run.error
    kept.current_iteration = run.current_iteration
    session.execute(update(Run).where(Run.parent_run_id == run.id, Run.forked_from_iteration > index,
                                      Run.id != kept.id)
                    .values(parent_run_id=kept.id).execution_options(synchronize_session="fetch"))
    session.execute(update(Iteration).where(Iteration.run_id == run.id).values(run_id=kept.id)
                    .execution_options(synchronize_session="fetch"))
    session.expire(run, ["iterations"])
    copy_history(session, kept.id, run, index)
    run.auto = False  # the person gives iteration index's feedback anew
    run.updated_at = utcnow()
    return kept


def family(session: Session, run: Run) -> list[Run]:
    """Every run connected to ``run`` by fork or revert (same owner), root first, then by id."""
    root = run
    seen = {run.id}
    while root.parent_run_id is not None:
        parent = session.get(Run, root.parent_run_id)
        if parent is None or parent.owner_id != run.owner_id or parent.id in seen:
            break
        seen.add(parent.id)
        root = parent
    out, queue = [root], deque([root.id])
    found = {root.id}
    while queue:
        children = session.scalars(select(Run).where(Run.parent_run_id == queue.popleft(),
                                                     Run.owner_id == run.owner_id).order_by(Run.id))
        for child in children:
            if child.id not in found:
                found.add(child.id)
                out.append(child)
                queue.append(child.id)
    return [out[0], *sorted(out[1:], key=lambda r: r.id)]
