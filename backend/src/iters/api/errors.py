"""Errors as JSON (:class:`~iters.api.schemas.ErrorOut`) and the request body size limit."""
from __future__ import annotations

import json
import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError, SQLAlchemyError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from iters.api.schemas import ErrorOut

log = logging.getLogger("iters.api")


class ApiError(Exception):
    """An error answer: HTTP status, a stable ``code`` and a ``detail`` that says what to fix."""

    def __init__(self, status: int, code: str, detail: str, *, field: str | None = None,
                 location: dict[str, int] | None = None, headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.status = status
        self.code = code
        self.detail = detail
        self.field = field
        self.location = location
        self.headers = headers


def not_found(what: str) -> ApiError:
    return ApiError(404, "not_found", f"{what} not found")


def invalid(detail: str, field: str | None = None, **kw: Any) -> ApiError:
    return ApiError(422, "invalid", detail, field=field, **kw)


def conflict(detail: str, field: str | None = None) -> ApiError:
    """A request the schema allows that the current state refuses (e.g. a value another record decides)."""
    return ApiError(409, "conflict", detail, field=field)


def _loc(loc: tuple[Any, ...] | list[Any]) -> str:
    parts = [str(p) for p in loc if p not in ("body",)]
    return ".".join(parts) or "body"


def allowed_methods(request: Request) -> list[str]:
    """Every method some route takes at this path (FastAPI makes one route per method, and a 405
    would otherwise name only the first). The UI's catch-all page does not count for API paths."""
    api_path = request.url.path.startswith("/api/")
    routes = [r for r in request.app.router.routes if not (api_path and getattr(r, "name", None) == "ui")]
    return [method for method in ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")
            if any(r.matches({**request.scope, "method": method})[0] is Match.FULL for r in routes)]


def install_error_handlers(app: FastAPI) -> None:
    """Register handlers so that every error is an ``ErrorOut`` JSON body."""

    @app.exception_handler(ApiError)
    async def _api_error(_: Request, exc: ApiError) -> JSONResponse:
        payload = ErrorOut(detail=exc.detail, code=exc.code, field=exc.field,
                           location=exc.location).model_dump(exclude_none=True)
        return JSONResponse(payload, status_code=exc.status, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        items = []
        for err in exc.errors():
            loc = [p if isinstance(p, (str, int)) else str(p) for p in err.get("loc", ())]
            items.append({"loc": loc, "msg": str(err.get("msg", "")), "type": str(err.get("type", ""))})
        if items and items[0]["type"] == "json_invalid":
            detail = "the request body is not valid JSON: " + items[0]["msg"]
        else:
            detail = "; ".join(f"{_loc(i['loc'])}: {i['msg']}" for i in items[:10]) or "invalid request"
        first = _loc(items[0]["loc"]) if items else None
        payload = ErrorOut(detail=detail, code="invalid_request", field=first,
                           errors=items).model_dump(exclude_none=True)
        return JSONResponse(payload, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized"}.get(exc.status_code, "error")
        detail = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            allowed = allowed_methods(request) or [m.strip() for m in headers.get("Allow", "").split(",") if m.strip()]
            if allowed:
                headers["Allow"] = ", ".join(allowed)
                detail = f"{request.method} is not allowed on {request.url.path}; use {' or '.join(allowed)}"
        payload = ErrorOut(detail=detail, code=code).model_dump(exclude_none=True)
        return JSONResponse(payload, status_code=exc.status_code, headers=headers or None)

    @app.exception_handler(OperationalError)
    async def _db_busy(_: Request, exc: OperationalError) -> JSONResponse:
        log.warning("database unavailable: %s", exc)
        payload = ErrorOut(detail="the database is busy or unavailable; retry in a moment",
                           code="db_unavailable").model_dump(exclude_none=True)
        return JSONResponse(payload, status_code=503, headers={"Retry-After": "1"})

    @app.exception_handler(SQLAlchemyError)
    async def _db_error(_: Request, exc: SQLAlchemyError) -> JSONResponse:
        log.exception("database error", exc_info=exc)
        payload = ErrorOut(detail="internal database error", code="db_error").model_dump(exclude_none=True)
        return JSONResponse(payload, status_code=500)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        # A bug, not the request: the answer names no path or host. The server re-raises it after
        # this answer, so its traceback is logged once there.
        log.error("unexpected %s on %s %s", type(exc).__name__, request.method, request.url.path)
        payload = ErrorOut(detail="internal error; it was logged on the server", code="internal_error")
        return JSONResponse(payload.model_dump(exclude_none=True), status_code=500)


class BodySizeLimit:
    """Pure ASGI middleware: answer 413 when a request body exceeds ``max_bytes``.

    Checks ``Content-Length`` up front and counts streamed chunks (chunked uploads) as they arrive.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_bytes
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    size = int(value)
                except ValueError:
                    size = 0
                if size > limit:
                    await self._reject(send)
                    return
        seen = 0
        too_big = False

        async def limited_receive() -> Message:
            nonlocal seen, too_big
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    too_big = True
                    raise _TooLarge()
            return msg

        started = False
        replaced = False

        async def guarded_send(msg: Message) -> None:
            # The app may catch the error raised while reading (FastAPI answers 400): answer 413 instead.
            nonlocal started, replaced
            if replaced:
                return
            if msg["type"] == "http.response.start":
                if too_big:
                    replaced = True
                    started = True
                    await self._reject(send)
                    return
                started = True
            await send(msg)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except _TooLarge:
            if not started:
                await self._reject(send)
        except Exception:
            if too_big and not started:
                await self._reject(send)
            else:
                raise

    async def _reject(self, send: Send) -> None:
        body = json.dumps({"detail": f"request body too large: the limit is {self.max_bytes} bytes",
                           "code": "body_too_large"}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


class _TooLarge(Exception):
    pass


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorOut, "description": "the request could not be read (e.g. a malformed body)"},
    401: {"model": ErrorOut, "description": "missing or invalid bearer token"},
    404: {"model": ErrorOut, "description": "not found (or not yours)"},
    413: {"model": ErrorOut, "description": "request body too large"},
    422: {"model": ErrorOut, "description": "invalid request: `detail` says what to fix"},
    503: {"model": ErrorOut, "description": "database busy; retry"},
}


#: the 304 answer of a GET with an ETag (If-None-Match matched it)
NOT_MODIFIED: dict[str, Any] = {"description": "not modified (If-None-Match matched the ETag)"}


def responses(*extra: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI responses of a route: the common errors plus ``extra`` (e.g. 409)."""
    out = dict(ERROR_RESPONSES)
    for status in extra:
        out[status] = {"model": ErrorOut, "description": {
            409: "conflict with the current state", 429: "too many requests of this kind open: retry later",
        }.get(status, "error")}
    return out
