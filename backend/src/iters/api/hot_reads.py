"""GET run and GET iterations from bytes cached per database version.

The UI polls both while a run trains. One indexed query reads what their data's version is (the run's
``updated_at``; its iterations' count and latest ``updated_at`` and its marks' count and highest id, since
``n_marks`` counts them) and checks the owner; the JSON built for that version is cached in the process
(``AppState.read_cache``, gzip beside it) and sent with an ``ETag`` (``If-None-Match`` → 304). A version
is what the database says, so every API process builds the same bytes and the same ETag; a miss (or a
run that is not the user's) takes the ordinary path.
"""
from __future__ import annotations

import gzip
import hashlib
from typing import Any, Callable, Hashable

from fastapi import Request, Response
from sqlalchemy import bindparam, func, select
from sqlalchemy.orm import Session

from iters.api.deps import AppState
from iters.store.models import Iteration, Mark, Run

__all__ = ["run_version", "iterations_version", "cached_json"]

_GZIP_MIN = 1024

_RUN_VERSION = select(Run.updated_at).where(Run.id == bindparam("run_id"), Run.owner_id == bindparam("owner_id"))

_ITERATIONS_VERSION = select(
    Run.updated_at,
    select(func.count(Iteration.id)).where(Iteration.run_id == Run.id).scalar_subquery(),
    select(func.max(Iteration.updated_at)).where(Iteration.run_id == Run.id).scalar_subquery(),
    select(func.count(Mark.id)).join(Iteration, Mark.iteration_id == Iteration.id)
    .where(Iteration.run_id == Run.id).scalar_subquery(),
    select(func.max(Mark.id)).join(Iteration, Mark.iteration_id == Iteration.id)
    .where(Iteration.run_id == Run.id).scalar_subquery(),
).where(Run.id == bindparam("run_id"), Run.owner_id == bindparam("owner_id"))


def run_version(session: Session, run_id: int, owner_id: int) -> tuple[Any, ...] | None:
    """The run's version, or None if it is not this user's (or missing)."""
    row = session.connection().execute(_RUN_VERSION, {"run_id": run_id, "owner_id": owner_id}).first()
    return None if row is None else ("run", run_id, str(row[0]))


def iterations_version(session: Session, run_id: int, owner_id: int) -> tuple[Any, ...] | None:
    """The version of the run's iteration list (with their mark counts), or None if not this user's."""
    row = session.connection().execute(_ITERATIONS_VERSION, {"run_id": run_id, "owner_id": owner_id}).first()
    return None if row is None else ("iterations", run_id, *(str(v) for v in row[1:]))


def cached_json(request: Request, state: AppState, key: Hashable, build: Callable[[], bytes]) -> Response:
    """The JSON of ``key``'s version: 304 if the client has it, else cached bytes (built once by ``build``)."""
    etag = '"' + hashlib.blake2b(repr(key).encode(), digest_size=12).hexdigest() + '"'
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers={"ETag": etag})
    headers = {"ETag": etag, "Cache-Control": "no-cache", "Vary": "Accept-Encoding"}
    gzip_ok = "gzip" in request.headers.get("accept-encoding", "")
    if gzip_ok and (packed := state.read_cache.get(("gz", key))) is not None:
        return Response(packed, media_type="application/json", headers={**headers, "Content-Encoding": "gzip"})
    body = state.read_cache.get(key)
    if body is None:
        body = build()
        state.read_cache.put(key, body)
    if gzip_ok and len(body) > _GZIP_MIN:
        packed = gzip.compress(body, compresslevel=6, mtime=0)
        state.read_cache.put(("gz", key), packed)
        return Response(packed, media_type="application/json", headers={**headers, "Content-Encoding": "gzip"})
    return Response(body, media_type="application/json", headers=headers)
