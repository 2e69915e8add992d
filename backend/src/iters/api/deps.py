"""FastAPI dependencies: app state, DB sessions, the current user, the queue and the env catalog."""
from __future__ import annotations

from collections import OrderedDict
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from threading import Lock
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from iters.api.catalog import TaskCatalog
from iters.api.errors import ApiError
from iters.queue import TaskQueue
from iters.settings import Settings
from iters.store import users as users_repo
from iters.store.models import User


class BytesCache:
    """A small thread-safe LRU of serialised responses keyed by (iteration id, summary version)."""

    def __init__(self, max_items: int = 128) -> None:
        self._data: OrderedDict[tuple[int, int], bytes] = OrderedDict()
        self._lock = Lock()
        self.max_items = max_items

    def get(self, key: tuple[int, int]) -> bytes | None:
        with self._lock:
            value = self._data.get(key)
            if value is not None:
                self._data.move_to_end(key)
            return value

    def put(self, key: tuple[int, int], value: bytes) -> None:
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
    local_user_id: int | None = None
    token_cache: dict[str, tuple["CurrentUser", float]] = field(default_factory=dict)
    events_poll_s: float = 0.5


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


TOKEN_CACHE_S = 30.0


def _user_for_token(state: AppState, token: str) -> CurrentUser | None:
    digest = users_repo.hash_token(token, state.settings.secret_key)
    hit = state.token_cache.get(digest)
    now = time.monotonic()
    if hit is not None and now - hit[1] < TOKEN_CACHE_S:
        return hit[0]
    with state.read_sessions() as session:
        user: User | None = users_repo.user_by_token(session, token, state.settings.secret_key)
        found = CurrentUser(user.id, user.name) if user is not None else None
    if found is not None:
        if len(state.token_cache) > 10_000:
            state.token_cache.clear()
        state.token_cache[digest] = (found, now)
    return found


# Documents the bearer scheme in OpenAPI; the header itself is parsed by :func:`_bearer`.
bearer_scheme = HTTPBearer(auto_error=False, description="a token from `iters user create` "
                                                         "(not needed in local single-user mode)")


async def get_current_user(
    request: Request,
    state: State,
    _credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)] = None,
) -> CurrentUser:
    """The user of a request: bearer token; without one, the local user when auth is not required.

    Known tokens are cached for 30 s (a revoked token stops working within that time).
    """
    token = _bearer(request)
    if token is not None:
        found = await run_in_threadpool(_user_for_token, state, token)
        if found is None:
            raise ApiError(401, "unauthorized", "unknown or revoked token",
                           headers={"WWW-Authenticate": "Bearer"})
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
