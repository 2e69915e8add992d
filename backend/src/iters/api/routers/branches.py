"""Branches of a run's feedback: fork at an iteration, revert to one, and the family of branches.

A branch starts at iteration i awaiting feedback, with the agent of chunk i, B/M and R_s from before i's
feedback and the parent's history up to there (``iters.store.branches``, ``iters.core.run_branch``). The
run directory is shared by hard link (files are only ever replaced, never changed in place), so no
branch can change another's files. No worker task is needed: the branch awaits feedback at once.
"""
from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

from fastapi import APIRouter
from sqlalchemy import select

from iters.api.deps import DbSession, ReadSession, State, UserDep
from iters.api.errors import ApiError, not_found, responses
from iters.api.routers.common import RunId, iteration_out, mark_counts, owned_run, run_out
from iters.api.schemas import BranchFamily, BranchIn, BranchRun, RevertOut, RunOut
from iters.core.run_branch import BranchUnavailable, branch_problem, copy_run_dir, retarget_config
from iters.core.run_dir import RunDir
from iters.settings import Settings
from iters.store import branches
from iters.store import iterations as it_repo
from iters.store.models import Run

log = logging.getLogger("iters.api")
router = APIRouter(tags=["branches"])


def run_dir(settings: Settings, run_id: int) -> Path:
    """A run's artifact directory, as the worker names it."""
    return RunDir.of(settings.artifacts_dir, run_id).root


def _refused(exc: Exception) -> ApiError:
    headers = {"Retry-After": "5"} if getattr(exc, "reason", None) == "claimed" else None
    return ApiError(409, "conflict", str(exc), headers=headers)


def _files_problem(settings: Settings, run_id: int, index: int) -> ApiError | None:
    problem = branch_problem(run_dir(settings, run_id), index)
    if problem is None:
        return None
    return ApiError(409, "conflict", f"cannot branch run {run_id} at iteration {index}: {problem}")


@router.post("/runs/{run_id}/fork", response_model=RunOut, status_code=201, responses=responses(409))
def fork_run(run_id: RunId, body: BranchIn, state: State, session: DbSession, user: UserDep) -> RunOut:
    """A new run sharing this run's history up to ``iteration``: the same agent, feedback buffer and R_s,
    its summary to mark again. Its marks from that iteration on are its own; the run is not changed.

    The iteration must await feedback or be done (its feedback is not copied: the fork gives its own).
    A 409 says why not, e.g. the iteration's replay buffer was pruned (a run keeps its latest two).
    """
    run = owned_run(session, run_id, user.id)
    try:
        branches.check_branch_point(session, run, body.iteration)
    except branches.BranchRefused as exc:
        raise _refused(exc) from None
    problem = _files_problem(state.settings, run.id, body.iteration)
    if problem is not None:
        raise problem
    fork = branches.fork(session, run, body.iteration)
    target = run_dir(state.settings, fork.id)
    try:
        copy_run_dir(run_dir(state.settings, run.id), target, body.iteration)
    except BranchUnavailable as exc:
        session.rollback()
        raise ApiError(409, "conflict", f"cannot fork run {run.id} at iteration {body.iteration}: {exc}") from None
    except FileNotFoundError:  # the run's directory moved meanwhile (a revert of it)
        session.rollback()
        raise ApiError(409, "conflict", f"run {run.id} changed while it was forked; retry",
                       headers={"Retry-After": "1"}) from None
    try:
        session.commit()
    except BaseException:
        shutil.rmtree(target, ignore_errors=True)
        raise
    session.refresh(fork)
    return run_out(fork)


@router.post("/runs/{run_id}/revert", response_model=RevertOut, responses=responses(409))
def revert_run(run_id: RunId, body: BranchIn, state: State, session: DbSession, user: UserDep) -> RevertOut:
    """Take the run back to ``iteration``, awaiting new feedback there with the agent, B/M and R_s it had
    then. Nothing is deleted: the run's iterations as they were (later ones included, with their files) are
    kept as a new branch (``kept``), whose parent is this run.

    The run must not be worked on (awaiting feedback, stopped, done or failed; stop it first otherwise).
    """
    owned_run(session, run_id, user.id)
    run = session.scalars(select(Run).where(Run.id == run_id).with_for_update()
                          .execution_options(populate_existing=True)).one()
    try:
        kept = branches.revert(session, run, body.iteration, stale_after_s=state.settings.stale_after_s)
    except branches.BranchRefused as exc:
        session.rollback()
        raise _refused(exc) from None
    problem = _files_problem(state.settings, run.id, body.iteration)
    if problem is not None:
        session.rollback()
        raise problem
    here, there = run_dir(state.settings, run.id), run_dir(state.settings, kept.id)
    os.rename(here, there)  # the whole directory, as it was, goes with the kept iterations
    try:
        retarget_config(there)
        copy_run_dir(there, here, body.iteration)
        session.commit()
    except BaseException as exc:
        session.rollback()
        shutil.rmtree(here, ignore_errors=True)
        os.rename(there, here)
        retarget_config(here)
        if isinstance(exc, BranchUnavailable):
            raise ApiError(409, "conflict", f"cannot revert run {run.id} to iteration {body.iteration}: "
                                            f"{exc}") from None
        raise
    session.refresh(run)
    session.refresh(kept)
    return RevertOut(run=run_out(run), kept=run_out(kept))


@router.get("/runs/{run_id}/branches", response_model=BranchFamily, responses=responses())
def branch_family(run_id: RunId, session: ReadSession, user: UserDep) -> BranchFamily:
    """The run and every run it is connected to by fork or revert, each with its iterations (for one chart)."""
    run = owned_run(session, run_id, user.id)
    runs = branches.family(session, run)
    if not runs:
        raise not_found(f"run {run_id}")
    out = []
    for r in runs:
        counts = mark_counts(session, r.id)
        out.append(BranchRun(run=run_out(r), iterations=[iteration_out(it, counts.get(it.id, 0))
                                                        for it in it_repo.list_iterations(session, r.id)]))
    return BranchFamily(root_id=runs[0].id, runs=out)
