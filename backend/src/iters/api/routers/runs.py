"""Runs: create (validated against the environment), list, get, stop, delete, export."""
from __future__ import annotations

import csv
import io
import json
import logging
from typing import Any, Literal

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError

from iters.api.checks import env_kwargs_problem
from iters.api import hot_reads
from iters.api.deps import DbSession, ReadSession, State, UserDep, revoked
from iters.api.errors import NOT_MODIFIED, ApiError, invalid, not_found, responses
from iters.api.routers.common import RunId, iteration_out, mark_counts, owned_run, run_out
from iters.api.schemas import ExportMark, Page, RunCreate, RunExport, RunOut
from iters.core.explanations import explanation_to_dict
from iters.core.params import ParamError, RunParams
from iters.core.params import resolve_params as core_resolve
from iters.core.spec import TaskSpec
from iters.queue import DELETE_RUN_FILES, START_RUN
from iters.store.claims import PHASE_OF_TASK
from iters.store import iterations as it_repo
from iters.store import marks as marks_repo
from iters.store import runs as runs_repo

log = logging.getLogger("iters.api")
router = APIRouter(tags=["runs"])

def _task_or_422(state: State, name: str) -> TaskSpec:
    task = state.catalog.get_task(name)
    if task is None:
        known = ", ".join(sorted(t.name for t in state.catalog.list_tasks())) or "none"
        raise invalid(f"unknown environment {name!r}; choose one of: {known}", field="env")
    return task


def resolve_params(task: TaskSpec, body: RunCreate) -> RunParams:
    """The run's parameters: the body's values over the environment's defaults, checked by the core's
    :func:`iters.core.params.resolve_params` (a 422 names the field and what to fix)."""
    try:
        params = core_resolve(body.params(), task)
    except ParamError as exc:
        raise invalid(exc.message, field=exc.field) from None
    if body.env_kwargs:  # the environment itself decides, as it will in the worker
        problem = env_kwargs_problem(task, params.env_kwargs)
        if problem is not None:
            raise invalid(problem, field="env_kwargs")
    if body.auto and task.simulated_user is None:
        raise invalid(f"environment {task.name!r} has no simulated user; set auto to false", field="auto")
    if body.simulated_user != "default" and not body.auto:
        raise invalid("simulated_user only applies to runs the worker answers itself; set auto to true",
                      field="simulated_user")
    if body.auto:
        try:
            task.user(body.simulated_user)
        except ValueError as exc:
            raise invalid(str(exc), field="simulated_user") from None
    return params


@router.post("/runs", response_model=RunOut, status_code=201, responses=responses())
def create_run(body: RunCreate, state: State, session: DbSession, user: UserDep) -> RunOut:
    """Start a run: parameters are checked against the environment, then the worker is asked to start."""
    task = _task_or_422(state, body.env)
    params = resolve_params(task, body)
    try:
        run = runs_repo.create_run(session, user.id, params=params.model_dump(mode="json"), name=body.name,
                                   auto=body.auto, evaluate_baselines=body.evaluate_baselines)
        session.commit()
    except IntegrityError:  # the owner was deleted after the token was checked
        session.rollback()
        raise revoked() from None
    try:
        state.queue.enqueue(START_RUN, run_id=run.id)
    except Exception:  # broker down: the run is kept, marked failed (the broker's address goes to the log only)
        log.exception("enqueue %s failed", START_RUN)
        runs_repo.set_run_status(session, run.id, "failed",
                                 error="could not reach the task queue when the run was created")
        raise ApiError(503, "queue_unavailable",
                       f"run {run.id} was saved but the task queue is unreachable; start a new run later")
    session.refresh(run)
    return run_out(run)


@router.get("/runs", response_model=Page[RunOut], responses=responses())
def list_runs(
    session: ReadSession,
    user: UserDep,
    limit: int = Query(50, ge=1, le=200),
    offset: int = Query(0, ge=0, le=1_000_000_000),
    status: Literal["queued", "running", "awaiting_feedback", "stopped", "done", "failed"] | None = None,
) -> Page[RunOut]:
    """Your runs, newest first."""
    rows, total = runs_repo.list_runs(session, user.id, limit=limit, offset=offset, status=status)
    return Page[RunOut](items=[run_out(r) for r in rows], total=total, limit=limit, offset=offset)


@router.get("/runs/{run_id}", response_model=RunOut, responses={**responses(), 304: NOT_MODIFIED})
def get_run(run_id: RunId, request: Request, state: State, session: ReadSession, user: UserDep) -> Response:
    """The run's status, parameters and progress (cached per version of the run, with an ``ETag``)."""
    key = hot_reads.run_version(session, run_id, user.id)
    if key is None:
        owned_run(session, run_id, user.id)  # the 404
    return hot_reads.cached_json(request, state, key,
                                 lambda: run_out(owned_run(session, run_id, user.id)).model_dump_json().encode())


@router.post("/runs/{run_id}/stop", response_model=RunOut, responses=responses())
def stop_run(run_id: RunId, session: DbSession, user: UserDep) -> RunOut:
    """Stop a run (idempotent): the worker ends it before its next chunk. Done/failed runs stay."""
    run = owned_run(session, run_id, user.id)
    runs_repo.stop_run(session, run.id)
    session.refresh(run)
    return run_out(run)




@router.post("/runs/{run_id}/resume", response_model=RunOut, responses=responses(409))
def resume_run(run_id: RunId, state: State, session: DbSession, user: UserDep) -> RunOut:
    """Resume a stopped or failed run where it stood (once the cause of a failure is fixed).

    The current iteration goes on from its last completed phase: a chunk restarts from the previous
    checkpoint, feedback is applied again with the iteration's marks, and a failed phase gets its
    attempts back. Idempotent: a run that is going on is returned as it is. A done run is a 409, and so
    is a stopped run whose worker is still finishing a chunk (retry shortly).
    """
    run = owned_run(session, run_id, user.id)
    try:
        step = runs_repo.resume_run(session, run.id, stale_after_s=state.settings.stale_after_s)
    except runs_repo.RunNotResumable as exc:
        headers = {"Retry-After": "5"} if exc.reason == "claimed" else None
        raise ApiError(409, "conflict", str(exc), headers=headers) from None
    if step is not None:
        name, index = step
        kwargs = {"run_id": run.id} if name == "start_run" else {"run_id": run.id, "iteration": index}
        try:
            state.queue.enqueue(PHASE_OF_TASK[name].queue_task, **kwargs)
        except Exception:  # the run stays resumed: the worker's recovery sweep sends the task later
            log.exception("enqueue %s after resuming run %s failed", name, run.id)
            if index:
                it_repo.note_enqueue_failed(session, run.id, index)
            raise ApiError(503, "queue_unavailable", f"run {run.id} was resumed, but the task queue is "
                           "unreachable; the worker picks the run up once the queue is back") from None
    session.refresh(run)
    return run_out(run)


@router.delete("/runs/{run_id}", status_code=204, responses=responses(409))
def delete_run(run_id: RunId, state: State, session: DbSession, user: UserDep) -> Response:
    """Delete a stopped, done or failed run with its iterations, trajectories and marks.

    A run still in progress is a 409: stop it first (``POST /runs/{id}/stop``). So is a stopped run
    whose worker is still finishing a chunk (its claim has a fresh heartbeat): retry shortly. The
    run's files are removed by the worker afterwards (``iters.delete_run_files``); if the task queue
    is unreachable the run is deleted all the same and its files stay behind.
    """
    run = owned_run(session, run_id, user.id)
    try:
        deleted = runs_repo.delete_run(session, run.id, user.id, stale_after_s=state.settings.stale_after_s)
    except runs_repo.RunNotDeletable as exc:
        headers = {"Retry-After": "5"} if exc.reason == "claimed" else None
        raise ApiError(409, "conflict", str(exc), headers=headers) from None
    if not deleted:  # deleted by a concurrent request
        raise not_found(f"run {run_id}")
    try:
        state.queue.enqueue(DELETE_RUN_FILES, run_id=run_id)
    except Exception as exc:  # the files only take disk space; nothing reads them any more
        log.warning("run %s deleted, but enqueueing %s failed (its files stay): %s", run_id,
                    DELETE_RUN_FILES, exc)
    return Response(status_code=204)


@router.get(
    "/runs/{run_id}/export",
    response_model=RunExport,
    responses={**responses(), 200: {"content": {"text/csv": {}}, "description": "JSON or CSV"}},
)
def export_run(
    run_id: RunId,
    session: ReadSession,
    user: UserDep,
    format: Literal["json", "csv"] = Query("json", description="json: everything; csv: one table"),
    table: Literal["marks", "iterations", "params"] = Query("marks", description="which table as CSV"),
) -> Any:
    """A run's parameters, feedback (marks with explanations) and per-iteration metrics, as JSON or CSV
    (one table: ``params`` has one row per parameter, objects as JSON)."""
    run = owned_run(session, run_id, user.id)
    counts = mark_counts(session, run.id)
    iterations = [iteration_out(it, counts.get(it.id, 0)) for it in it_repo.list_iterations(session, run.id)]
    marks = [
        ExportMark(id=m.id, iteration=i, trajectory_id=m.trajectory_id, trajectory_rank=r,
                   start_step=m.start_step, end_step=m.end_step, explanation=m.explanation,
                   author=author, created_at=m.created_at)
        for m, i, r, author in marks_repo.authored_marks_of_run(session, run.id)
    ]
    if format == "json":
        data = RunExport(run=run_out(run), iterations=iterations, marks=marks)
        return JSONResponse(json.loads(data.model_dump_json()),
                            headers={"Content-Disposition": f'attachment; filename="run-{run.id}.json"'})
    buf = io.StringIO()
    writer = csv.writer(buf)
    if table == "marks":
        writer.writerow(["run", "iteration", "mark", "trajectory_id", "trajectory_rank", "start_step",
                         "end_step", "kind", "features", "rule", "author", "created_at"])
        for mk in marks:
            e = explanation_to_dict(mk.explanation)
            writer.writerow([run.id, mk.iteration, mk.id, mk.trajectory_id, mk.trajectory_rank, mk.start_step,
                             mk.end_step, e.get("kind"), " ".join(e.get("features") or []), e.get("rule", ""),
                             mk.author or "", mk.created_at.isoformat()])
    elif table == "params":
        writer.writerow(["run", "param", "value"])
        for key, value in run_out(run).params.model_dump(mode="json").items():
            writer.writerow([run.id, key, json.dumps(value) if isinstance(value, (dict, list)) else value])
    else:
        keys = sorted({k for it in iterations for k, v in it.metrics.items() if not isinstance(v, (dict, list))})
        writer.writerow(["run", "iteration", "status", "steps_done", "n_marks", *keys])
        for it in iterations:
            writer.writerow([run.id, it.index, it.status, it.steps_done, it.n_marks,
                             *[it.metrics.get(k, "") for k in keys]])
    return Response(buf.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="run-{run.id}-{table}.csv"'})
