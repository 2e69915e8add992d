"""Iterations: list, get, the summary trajectories (fast cached path), and the idempotent submit."""
from __future__ import annotations

import gzip
import json
import logging

from fastapi import APIRouter, Request, Response
from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from iters.api import hot_reads
from iters.api.deps import AppState, DbSession, ReadSession, State, UserDep
from iters.api.errors import NOT_MODIFIED, ApiError, conflict, not_found, responses
from iters.api.routers.common import IterIndex, RunId, iteration_out, mark_counts, owned_iteration, owned_run
from iters.api.schemas import IterationOut, Page, SubmitOut, TrajectoryList
from iters.queue import APPLY_FEEDBACK
from iters.store import iterations as it_repo
from iters.store.iterations import _jsonable
from iters.store.models import RUN_TERMINAL, Iteration, Run

log = logging.getLogger("iters.api")
router = APIRouter(tags=["iterations"])


@router.get("/runs/{run_id}/iterations", response_model=Page[IterationOut],
            responses={**responses(), 304: NOT_MODIFIED})
def list_iterations(run_id: RunId, request: Request, state: State, session: ReadSession, user: UserDep) -> Response:
    """All iterations of a run in order (at most n); cached per version of the list, with an ``ETag``."""
    key = hot_reads.iterations_version(session, run_id, user.id)
    if key is None:
        owned_run(session, run_id, user.id)  # the 404

    def build() -> bytes:
        run = owned_run(session, run_id, user.id)
        counts = mark_counts(session, run.id)
        items = [iteration_out(it, counts.get(it.id, 0)) for it in it_repo.list_iterations(session, run.id)]
        page = Page[IterationOut](items=items, total=len(items), limit=max(1, len(items)), offset=0)
        return page.model_dump_json().encode()
    return hot_reads.cached_json(request, state, key, build)


@router.get("/runs/{run_id}/iterations/{index}", response_model=IterationOut, responses=responses())
def get_iteration(run_id: RunId, index: IterIndex, session: ReadSession, user: UserDep) -> IterationOut:
    """Status (training, awaiting_feedback, shaping, done, failed), progress and metrics."""
    _, it = owned_iteration(session, run_id, index, user.id)
    return iteration_out(it, session=session)


_SUMMARY_KEY = (
    select(Iteration.id, Iteration.summary_version).join(Run, Iteration.run_id == Run.id)
    .where(Run.id == bindparam("run_id"), Run.owner_id == bindparam("owner_id"),
           Iteration.index == bindparam("index"))
)


@router.get("/runs/{run_id}/iterations/{index}/trajectories", response_model=TrajectoryList,
            responses={**responses(), 304: NOT_MODIFIED})
async def get_trajectories(run_id: RunId, index: IterIndex, request: Request, state: State,
                           session: ReadSession, user: UserDep) -> Response:
    """The iteration's summary: m trajectories by rank, each step with features, action, rewards, frame.

    Serialised once per summary version and cached in the process (the data only changes when the
    worker saves a summary or the R_s shaping of its steps). Sends an ``ETag``; a request with a
    matching ``If-None-Match`` gets ``304 Not Modified``; with ``Accept-Encoding: gzip`` the body is
    sent compressed (compressed once per version, too).
    """
    if state.engine.dialect.name == "sqlite":
        # A WAL read never waits for a lock: run the one indexed query inline (no thread hop).
        return _trajectories_response(run_id, index, request, state, session, user.id)
    return await run_in_threadpool(_trajectories_response, run_id, index, request, state, session, user.id)


def _trajectories_response(run_id: int, index: int, request: Request, state: AppState, session: Session,
                           owner_id: int) -> Response:
    # Hot path: two integers by one indexed query (no ORM entities); 404s take the slow path.
    user_id = owner_id
    found = session.connection().execute(
        _SUMMARY_KEY, {"run_id": run_id, "owner_id": user_id, "index": index}).first()
    if found is None:
        owned_iteration(session, run_id, index, user_id)
        raise not_found(f"iteration {index} of run {run_id}")  # pragma: no cover - raised above
    it_id, version = int(found[0]), int(found[1])
    key = (it_id, version)
    etag = f'"t{it_id}v{version}"'
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers={"ETag": etag})
    gzip_ok = "gzip" in request.headers.get("accept-encoding", "")
    headers = {"ETag": etag, "Cache-Control": "no-cache", "Vary": "Accept-Encoding"}
    if gzip_ok:
        packed = state.trajectory_cache.get((-it_id, version))
        if packed is not None:
            return Response(packed, media_type="application/json", headers={**headers, "Content-Encoding": "gzip"})
    body = state.trajectory_cache.get(key)
    if body is None:
        items = [
            {"id": row.id, "rank": row.rank, "env_return": row.env_return, "true_return": row.true_return,
             "train_return": row.train_return, "length": row.length, "metrics": row.metrics or {},
             "steps": row.steps or [], "final": row.final or {"features": None, "frame": None}}
            for row in it_repo.trajectories_of(session, it_id)
        ]
        payload = {"items": items, "total": len(items), "version": version}
        try:
            body = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
        except ValueError:  # NaN/inf written by some producer: send them as null
            body = json.dumps(_jsonable(payload), separators=(",", ":"), allow_nan=False).encode()
        state.trajectory_cache.put(key, body)
    if gzip_ok and len(body) > 1024:
        packed = gzip.compress(body, compresslevel=6, mtime=0)
        state.trajectory_cache.put((-it_id, version), packed)
        return Response(packed, media_type="application/json", headers={**headers, "Content-Encoding": "gzip"})
    return Response(body, media_type="application/json", headers=headers)


@router.post("/runs/{run_id}/iterations/{index}/submit", response_model=SubmitOut, responses=responses(409))
def submit(run_id: RunId, index: IterIndex, state: State, session: DbSession, user: UserDep) -> SubmitOut:
    """End this iteration's feedback (zero marks allowed) and let the worker shape and go on.

    Idempotent: only the request that moves the iteration from awaiting_feedback to shaping enqueues
    the feedback task; a repeated submit answers 200 with ``enqueued: false``.
    """
    run, it = owned_iteration(session, run_id, index, user.id)
    if run.status in RUN_TERMINAL and it.status == "awaiting_feedback":
        raise conflict(f"run {run_id} is {run.status}; its feedback can no longer be submitted")
    if it.status in ("training", "failed"):
        raise conflict(f"iteration {index} is {it.status}; submit once it awaits feedback")
    changed = it_repo.begin_feedback(session, run_id, index)
    if changed:
        try:
            state.queue.enqueue(APPLY_FEEDBACK, run_id=run_id, iteration=index)
        except Exception:  # the broker's address and error go to the log only
            log.exception("enqueue %s failed", APPLY_FEEDBACK)
            it_repo.undo_begin_feedback(session, run_id, index)
            raise ApiError(503, "queue_unavailable",
                           "the task queue is unreachable; your marks are kept, submit again later")
    session.expire_all()
    it = it_repo.get_iteration(session, run_id, index)
    assert it is not None
    return SubmitOut(iteration=iteration_out(it, session=session), enqueued=changed)
