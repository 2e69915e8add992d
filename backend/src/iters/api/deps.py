"""FastAPI dependencies: app state, DB sessions, the current user, the queue and the env catalog."""
from __future__ import annotations

import asyncio
from collections import OrderedDict
import logging
import time
from collections.abc import AsyncIterator
from contextvars import ContextVar
from dataclasses import dataclass, field
from threading import Lock
from typing import Annotated, Any, Hashable

import anyio
from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from sqlalchemy import Connection, Engine, bindparam, event, select
from sqlalchemy.orm import Session, SessionTransaction, sessionmaker

from iters.api.catalog import TaskCatalog
from iters.api.checks import RuleCheckCache
from iters.api.errors import ApiError
from iters.queue import TaskQueue
from iters.settings import Settings
from iters.store import users as users_repo
from iters.store.models import User

log = logging.getLogger("iters.api")


class BytesCache:
    """A small thread-safe LRU of serialised responses, keyed by what the database says of their data
    (e.g. (iteration id, summary version)), so every API process caches the same thing."""

    def __init__(self, max_items: int = 128) -> None:
        self._data: OrderedDict[Hashable, bytes] = OrderedDict()
        self._lock = Lock()
        self.max_items = max_items

    def get(self, key: Hashable) -> bytes | None:
        with self._lock:
            value = self._data.get(key)
            if value is not None:
                self._data.move_to_end(key)
            return value

    def put(self, key: Hashable, value: bytes) -> None:
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            while len(self._data) > self.max_items:
                self._data.popitem(last=False)


@dataclass
class AppState:
    """Everything a request needs, built once by ``create_app``."""

    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    read_sessions: sessionmaker[Session]
    queue: TaskQueue
    catalog: TaskCatalog
    trajectory_cache: BytesCache = field(default_factory=BytesCache)
    read_cache: BytesCache = field(default_factory=lambda: BytesCache(512))  # GET run / iterations (hot_reads)
    rule_checks: RuleCheckCache = field(default_factory=RuleCheckCache)  # rebuilt trajectories of rule marks
    local_user_id: int | None = None
    token_cache: dict[str, tuple["CurrentUser", float]] = field(default_factory=dict)
    events_poll_s: float = 0.5
    event_streams: "StreamSlots" = field(default_factory=lambda: StreamSlots())
    _mark_writers: tuple[Any, Any] | None = None  # (event loop, its CapacityLimiter)

    def __post_init__(self) -> None:
        # A cached token is re-checked on the request's own connection when its first transaction
        # begins: revocation is immediate at the cost of one indexed query, without a thread hop.
        for factory in (self.sessions, self.read_sessions):
            event.listen(factory, "after_begin", self._verify_token_on_begin)

    def _verify_token_on_begin(self, _session: Session, _tx: SessionTransaction, connection: Connection) -> None:
        verify_token(self, connection)

    def mark_writers(self) -> anyio.CapacityLimiter:
        """The first-come first-served limiter of the threads that write marks in this event loop
        (``settings.mark_write_threads``); built on first use, inside the loop."""
        loop = asyncio.get_running_loop()
        if self._mark_writers is None or self._mark_writers[0] is not loop:
            self._mark_writers = (loop, anyio.CapacityLimiter(self.settings.mark_write_threads))
        return self._mark_writers[1]


class StreamSlots:
    """How many event streams each user holds open in this process (``try_acquire`` / ``release``)."""

    def __init__(self) -> None:
        self._open: dict[int, int] = {}
        self._lock = Lock()

    def try_acquire(self, user_id: int, limit: int) -> bool:
        with self._lock:
            if self._open.get(user_id, 0) >= limit:
                return False
            self._open[user_id] = self._open.get(user_id, 0) + 1
            return True

    def release(self, user_id: int) -> None:
        with self._lock:
            left = self._open.get(user_id, 0) - 1
            if left > 0:
                self._open[user_id] = left
            else:
                self._open.pop(user_id, None)

    def held(self, user_id: int) -> int:
        with self._lock:
            return self._open.get(user_id, 0)


# Dependencies are ``async`` and do no blocking I/O (a Session connects lazily, inside the route's
# single worker-thread call), so a request costs one threadpool hop, not one per dependency.
async def get_state(request: Request) -> AppState:
    return request.app.state.iters


State = Annotated[AppState, Depends(get_state)]


async def get_session(state: State) -> AsyncIterator[Session]:
    """A read-write session (committed by the route), closed after the request."""
    session = state.sessions()
    try:
        yield session
    finally:
        session.close()


async def get_read_session(state: State) -> AsyncIterator[Session]:
    """A read-only session (plain BEGIN on SQLite: readers never wait for each other)."""
    session = state.read_sessions()
    try:
        yield session
    finally:
        session.close()


DbSession = Annotated[Session, Depends(get_session)]
ReadSession = Annotated[Session, Depends(get_read_session)]


@dataclass(frozen=True)
class CurrentUser:
    id: int
    name: str


def _bearer(request: Request) -> str | None:
    header = request.headers.get("authorization")
    if header:
        scheme, _, token = header.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            raise ApiError(401, "unauthorized", "the Authorization header must be 'Bearer <token>'",
                           headers={"WWW-Authenticate": "Bearer"})
        return token.strip()
    return None  # tokens only in the header: a token in the URL ends up in proxy and access logs


# Known tokens -> users, so that a request needs no thread hop of its own to authenticate. Every
# cached answer is still checked against the database within the request (see ``verify_token``).
TOKEN_CACHE_S = 300.0


@dataclass
class _PendingCheck:
    """A cached token this request still has to confirm against the database."""

    state: AppState
    digest: str
    user_id: int
    done: bool = False


_pending: ContextVar[_PendingCheck | None] = ContextVar("iters_pending_token_check", default=None)
_TOKEN_OWNER = select(User.id).where(User.token_hash == bindparam("digest"))


def revoked() -> ApiError:
    return ApiError(401, "unauthorized", "unknown or revoked token: get a new one with `iters user token <name>`",
                    headers={"WWW-Authenticate": "Bearer"})


def verify_token(state: AppState, connection: Connection) -> None:
    """Confirm this request's cached token on ``connection`` (once per request); 401 if revoked."""
    check = _pending.get()
    if check is None or check.done or check.state is not state:
        return
    check.done = True
    owner = connection.execute(_TOKEN_OWNER, {"digest": check.digest}).scalar()
    if owner != check.user_id:
        state.token_cache.pop(check.digest, None)
        raise revoked()


def _verify_pending(state: AppState) -> None:
    """Confirm a pending check on a connection of its own (a request that used no session)."""
    with state.read_sessions() as session:
        session.connection()  # begins: ``verify_token`` runs


def _user_for_token(state: AppState, token: str) -> CurrentUser | None:
    with state.read_sessions() as session:
        user: User | None = users_repo.user_by_token(session, token, state.settings.secret_key)
        return CurrentUser(user.id, user.name) if user is not None else None


class TokenCheck:
    """Pure ASGI middleware: before a response starts, confirm a cached token the request did not
    confirm on a connection of its own (routes that never touched the database); answer 401 if revoked.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        replaced = False

        async def checked_send(msg: Message) -> None:
            nonlocal replaced
            if replaced:
                return
            if msg["type"] == "http.response.start":
                check = _pending.get()
                if check is not None and not check.done:
                    try:
                        await run_in_threadpool(_verify_pending, check.state)
                    except ApiError as exc:
                        replaced = True
                        await _send_error(send, exc)
                        return
                    except Exception:  # the database does not answer: the token cannot be confirmed
                        log.warning("cannot confirm a token: the database is unavailable", exc_info=True)
                        replaced = True
                        await _send_error(send, ApiError(503, "db_unavailable", "the database is busy or "
                                                         "unavailable; retry in a moment", headers={"Retry-After": "1"}))
                        return
            await send(msg)

        await self.app(scope, receive, checked_send)


async def _send_error(send: Send, exc: ApiError) -> None:
    import json

    body = json.dumps({"detail": exc.detail, "code": exc.code}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    headers += [(k.lower().encode(), v.encode()) for k, v in (exc.headers or {}).items()]
    await send({"type": "http.response.start", "status": exc.status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


# Documents the bearer scheme in OpenAPI; the header itself is parsed by :func:`_bearer`.
bearer_scheme = HTTPBearer(auto_error=False, description="a token from `iters user create` "
                                                         "(not needed in local single-user mode)")


async def get_current_user(
    request: Request,
    state: State,
    _credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)] = None,
) -> CurrentUser:
    """The user of a request: bearer token; without one, the local user when auth is not required.

    A known token is taken from the cache and confirmed on the request's first database transaction
    (or before its response, if it has none): a rotated or deleted token fails at once.
    """
    _pending.set(None)
    token = _bearer(request)
    if token is not None:
        digest = users_repo.hash_token(token, state.settings.secret_key)
        now = time.monotonic()
        hit = state.token_cache.get(digest)
        if hit is not None and now - hit[1] < TOKEN_CACHE_S:
            _pending.set(_PendingCheck(state, digest, hit[0].id))
            return hit[0]
        found = await run_in_threadpool(_user_for_token, state, token)
        if found is None:
            state.token_cache.pop(digest, None)
            raise revoked()
        if len(state.token_cache) > 10_000:
            state.token_cache.clear()
        state.token_cache[digest] = (found, now)
        return found
    if state.settings.auth_required:
        raise ApiError(401, "unauthorized", "this server needs a token: send 'Authorization: Bearer <token>'",
                       headers={"WWW-Authenticate": "Bearer"})
    if state.local_user_id is None:
        state.local_user_id = await run_in_threadpool(_local_user_id, state)
    return CurrentUser(state.local_user_id, users_repo.LOCAL_USER)


def _local_user_id(state: AppState) -> int:
    with state.sessions() as session:
        local = users_repo.ensure_local_user(session)
        session.commit()
        return local.id


UserDep = Annotated[CurrentUser, Depends(get_current_user)]
