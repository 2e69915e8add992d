"""``GET /runs/{id}/events``: server-sent events of a run's status and progress.

The stream polls the database (so it sees what any worker process writes) and sends an event only
when something changed: ``run`` (status, current iteration, error) and ``iteration`` (status,
progress, steps). A comment keeps idle connections alive. It ends when the run is stopped, done or
failed, or after ``timeout`` seconds (EventSource reconnects by itself). A user holds at most
``max_event_streams_per_user`` streams at once in one API process (429 beyond).
"""
from __future__ import annotations

import asyncio
import json
import time
import weakref
from collections.abc import AsyncIterator
from typing import Any

from fastapi import APIRouter, Query, Request
from sqlalchemy import select
from sse_starlette.sse import EventSourceResponse

from iters.api.deps import State, UserDep
from iters.api.errors import ApiError, responses
from iters.api.routers.common import RunId, owned_run
from iters.store.models import RUN_TERMINAL, Iteration, Run

router = APIRouter(tags=["events"])


def _snapshot(state: State, run_id: int) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    with state.read_sessions() as session:
        run = session.get(Run, run_id)
        if run is None:
            return None, []
        r = {"id": run.id, "status": run.status, "current_iteration": run.current_iteration, "error": run.error}
        its = [
            {"index": i, "status": s, "progress": round(float(p), 4), "steps_done": sd}
            for i, s, p, sd in session.execute(
                select(Iteration.index, Iteration.status, Iteration.progress, Iteration.steps_done)
                .where(Iteration.run_id == run_id).order_by(Iteration.index)
            )
        ]
        return r, its


@router.get(
    "/runs/{run_id}/events",
    responses={**responses(429), 200: {"content": {"text/event-stream": {}},
                                       "description": "events `run` and `iteration` (JSON data)"}},
)
async def run_events(
    run_id: RunId,
    request: Request,
    state: State,
    user: UserDep,
    timeout: float = Query(600.0, gt=0, le=3600.0, description="seconds before the stream ends"),
) -> EventSourceResponse:
    """Live status and progress of a run (``event: run`` / ``event: iteration``, JSON data)."""
    with state.read_sessions() as session:
        owned_run(session, run_id, user.id)
    poll = state.events_poll_s
    limit = state.settings.max_event_streams_per_user
    if not state.event_streams.try_acquire(user.id, limit):
        raise ApiError(429, "too_many_streams",
                       f"you already have {limit} live event streams open, the most one user may hold; "
                       "close one (another tab or client) or retry in a few seconds",
                       headers={"Retry-After": "5"})
    released = False

    def release() -> None:
        nonlocal released
        if not released:
            released = True
            state.event_streams.release(user.id)

    async def stream() -> AsyncIterator[dict[str, Any]]:
        try:
            last_run: dict[str, Any] | None = None
            last_its: dict[int, dict[str, Any]] = {}
            deadline = time.monotonic() + timeout
            while True:
                run, its = await asyncio.to_thread(_snapshot, state, run_id)
                if run is None:
                    return
                for it in its:
                    if last_its.get(it["index"]) != it:
                        last_its[it["index"]] = it
                        yield {"event": "iteration", "data": json.dumps({"run_id": run_id, **it})}
                if run != last_run:
                    last_run = run
                    yield {"event": "run", "data": json.dumps(run)}
                if run["status"] in RUN_TERMINAL or time.monotonic() >= deadline:
                    return
                if await request.is_disconnected():
                    return
                await asyncio.sleep(poll)
        finally:  # ended, client gone (the response acloses the stream) or cancelled
            release()

    events = stream()
    weakref.finalize(events, release)  # a stream that never started still gives its slot back
    return EventSourceResponse(events, ping=15, headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
