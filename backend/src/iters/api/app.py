"""The FastAPI application: ``create_app(settings=None, queue=None)`` (used by ``iters serve``)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse
from sqlalchemy import Engine

from iters.api.catalog import RegistryCatalog, TaskCatalog
from iters.api.deps import AppState, TokenCheck
from iters.api.errors import BodySizeLimit, install_error_handlers
from iters.api import events
from iters.api.schema_constraints import constrain
from iters.api.routers import activity, artifacts, branches, envs, health, iterations, mark_preview, marks, rules, runs
from iters.queue import TaskQueue
from iters.settings import Settings, get_settings
from iters.store.db import make_engine, make_session_factory

API_PREFIX = "/api/v1"


class LazyCeleryQueue:
    """Builds the Celery client on first enqueue (so the app starts even if the broker is down)."""

    def __init__(self, settings: Settings) -> None:
        self._settings = settings
        self._queue: Any = None

    def enqueue(self, task: str, **kwargs: Any) -> None:
        if self._queue is None:
            from iters.queue import CeleryQueue, make_celery

            self._queue = CeleryQueue(make_celery(self._settings))
        self._queue.enqueue(task, **kwargs)

    def ping(self) -> bool:
        """Whether the broker answers (``/healthz``); no Celery client is built for it."""
        from iters.queue import broker_reachable

        return broker_reachable(self._settings.broker_url)


def create_app(
    settings: Settings | None = None,
    queue: TaskQueue | None = None,
    *,
    catalog: TaskCatalog | None = None,
    engine: Engine | None = None,
    events_poll_s: float = 0.5,
) -> FastAPI:
    """Build the API. The database must already be migrated (``iters migrate`` / ``upgrade_db``)."""
    settings = settings or get_settings()
    engine = engine or make_engine(settings.database_url)
    state = AppState(
        settings=settings,
        engine=engine,
        sessions=make_session_factory(engine),
        read_sessions=make_session_factory(engine, readonly=True),
        queue=queue or LazyCeleryQueue(settings),
        catalog=catalog or RegistryCatalog(),
        events_poll_s=events_poll_s,
    )
    app = FastAPI(
        title="ITERS Studio API",
        version="1.0.0",
        description="Iterative reward shaping from human feedback: runs, iterations, summary "
                    "trajectories, marks with explanations, rules, live events.",
        openapi_url=f"{API_PREFIX}/openapi.json",
        docs_url=f"{API_PREFIX}/docs",
        redoc_url=None,
        telemetry=None if settings.telemetry else
        {"tracing": False, "metrics": False, "logs": False, "operation_spans": False},
    )
    app.state.iters = state
    _openapi_names_envs(app, state.catalog, auth_required=settings.auth_required)
    install_error_handlers(app)
    for module in (health, envs, runs, branches, iterations, mark_preview, marks, rules, artifacts, activity):
        app.include_router(module.router, prefix=API_PREFIX)
    app.include_router(events.router, prefix=API_PREFIX)
    app.add_middleware(TokenCheck)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["*"])
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    if settings.static_dir is not None:
        _mount_ui(app, Path(settings.static_dir))
    return app


def _openapi_names_envs(app: FastAPI, catalog: TaskCatalog, auth_required: bool = True) -> None:
    """The schema says what the server checks of the catalog's environments (names, features, users, env
    kwargs: :func:`iters.api.schema_constraints.constrain`; built on first use). Without ``auth_required``
    (local single-user mode) the bearer token is optional, as the server takes requests without one: each
    operation's ``security`` also lists the empty requirement."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            if not auth_required:
                for path in schema.get("paths", {}).values():
                    for op in path.values():
                        if isinstance(op, dict) and op.get("security") and {} not in op["security"]:
                            op["security"].append({})
            constrain(schema, list(catalog.list_tasks()))
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def _mount_ui(app: FastAPI, root: Path) -> None:
    """Serve the built UI at ``/`` with a single-page-app fallback to ``index.html``."""
    root = root.resolve()
    index = root / "index.html"

    @app.get("/{path:path}", include_in_schema=False)
    async def ui(path: str, request: Request) -> Any:
        if path.startswith(API_PREFIX.strip("/")):
            return JSONResponse({"detail": f"no API endpoint {request.url.path}", "code": "not_found"},
                                status_code=404)
        if "\x00" in path:  # no file has one; the OS would refuse the name
            return JSONResponse({"detail": "no such page: a path may not contain NUL (%00)", "code": "not_found"},
                                status_code=404)
        try:
            candidate = (root / path).resolve()
            found = bool(path) and candidate.is_file() and root in candidate.parents
        except (OSError, ValueError):  # a name the OS refuses (too long, invalid): not a file of the UI
            found = False
        if found:
            headers = {"Cache-Control": "public, max-age=31536000, immutable"} if "/assets/" in f"/{path}" else {}
            return FileResponse(candidate, headers=headers)
        if index.is_file():
            return FileResponse(index, headers={"Cache-Control": "no-cache"})
        return JSONResponse({"detail": "the UI is not built", "code": "not_found"}, status_code=404)
