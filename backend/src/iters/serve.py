"""``iters serve`` (migrate, then uvicorn serving the API and the built UI) and ``iters migrate``.

Both read the shared settings (:mod:`iters.settings`). ``iters serve`` serves ``frontend/dist`` as the
UI when it has been built and ``ITERS_STATIC_DIR`` is not set, so one URL serves the app and the API.
Neither imports torch.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# backend/src/iters/serve.py -> the repository root (editable installs only; images set ITERS_STATIC_DIR).
REPO_ROOT = Path(__file__).resolve().parents[3]

APP_FACTORY = "iters.api.app:create_app"


def default_static_dir() -> Path | None:
    """The UI build to serve: ``$ITERS_STATIC_DIR``, else ``frontend/dist`` of this checkout if built."""
    if os.environ.get("ITERS_STATIC_DIR"):
        return Path(os.environ["ITERS_STATIC_DIR"])
    for root in (Path.cwd(), REPO_ROOT):
        dist = root / "frontend" / "dist"
        if (dist / "index.html").is_file():
            return dist
    return None


def _apply_overrides(args: argparse.Namespace) -> None:
    """Command-line options become ITERS_* variables, so uvicorn's reloader children see them too."""
    for opt, var in (("host", "ITERS_HOST"), ("port", "ITERS_PORT"), ("database_url", "ITERS_DATABASE_URL")):
        value = getattr(args, opt, None)
        if value is not None:
            os.environ[var] = str(value)
    static = getattr(args, "static_dir", None)
    if static:
        os.environ["ITERS_STATIC_DIR"] = str(Path(static).resolve())
    elif not os.environ.get("ITERS_STATIC_DIR") and not getattr(args, "no_ui", False):
        found = default_static_dir()
        if found is not None:
            os.environ["ITERS_STATIC_DIR"] = str(found.resolve())
    from iters.settings import get_settings

    get_settings.cache_clear()


def migrate(database_url: str | None = None) -> str:
    """Bring the database schema up to date; returns the URL it migrated."""
    from iters.settings import get_settings

    url = database_url or get_settings().database_url
    if url.startswith("sqlite:///"):
        path = url.removeprefix("sqlite:///")
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
    from iters.store.migrate import upgrade_db

    upgrade_db(url)
    return url


def _redact(url: str) -> str:
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        creds, host = rest.rsplit("@", 1)
        return f"{scheme}://{creds.split(':', 1)[0]}:***@{host}"
    return url


def cmd_migrate(args: argparse.Namespace) -> int:
    _apply_overrides(args)
    url = migrate()
    print(f"iters: database {_redact(url)} is up to date", flush=True)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    _apply_overrides(args)
    from iters.settings import api_processes, get_settings

    try:
        settings = get_settings()
    except ValueError as exc:  # pydantic ValidationError is a ValueError
        print(f"iters: refusing to start: {exc}", file=sys.stderr)
        return 2
    settings.artifacts_dir.mkdir(parents=True, exist_ok=True)
    if not args.no_migrate:
        migrate(settings.database_url)
    import uvicorn

    # ITERS_APP_FACTORY=module:function serves another app factory (used by the supervisor's tests).
    spec = os.environ.get("ITERS_APP_FACTORY") or APP_FACTORY
    ui = f"UI from {settings.static_dir}" if settings.static_dir else "UI not built: API only"
    workers = 1 if args.reload else (args.workers or api_processes(settings))
    print(f"iters: serving http://{settings.host}:{settings.port}/ ({ui}; {workers} API "
          f"process{'es' if workers > 1 else ''})", flush=True)
    uvicorn.run(
        spec,
        factory=True,
        host=settings.host,
        port=settings.port,
        reload=args.reload,
        reload_dirs=[str(REPO_ROOT / "backend" / "src")] if args.reload else None,
        workers=None if args.reload else workers,
        log_level=args.log_level,
        proxy_headers=True,
        forwarded_allow_ips=os.environ.get("FORWARDED_ALLOW_IPS", "127.0.0.1"),
    )
    return 0


def cmd_user(args: argparse.Namespace) -> int:
    """Create a user (or give one a new token) and print the token once: the compose deployment
    requires bearer tokens, e.g. ``docker-compose exec api iters user create alice``."""
    _apply_overrides(args)
    from sqlalchemy import select

    from iters.settings import get_settings
    from iters.store import users as users_repo
    from iters.store.db import make_engine, make_session_factory, session_scope
    from iters.store.models import User

    settings = get_settings()
    migrate(settings.database_url)
    engine = make_engine(settings.database_url)
    try:
        with session_scope(make_session_factory(engine)) as session:
            user = session.scalars(select(User).where(User.name == args.name)).first()
            if args.action == "create":
                if user is not None:
                    print(f"iters: user {args.name!r} exists (use `iters user token {args.name}`)", file=sys.stderr)
                    return 1
                user, token = users_repo.create_user(session, args.name, settings.secret_key)
            else:
                if user is None:
                    print(f"iters: no user {args.name!r} (use `iters user create {args.name}`)", file=sys.stderr)
                    return 1
                token = users_repo.rotate_token(session, user, settings.secret_key)
    finally:
        engine.dispose()
    print(token)
    print(f"iters: bearer token of {args.name!r} (shown once; send it as 'Authorization: Bearer ...')",
          file=sys.stderr)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("serve", help="migrate the database, then serve the API (and the built UI)")
    p.add_argument("--host", default=None, help="bind address (default: ITERS_HOST, 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default: ITERS_PORT, 8000)")
    p.add_argument("--database-url", default=None, help="overrides ITERS_DATABASE_URL")
    p.add_argument("--static-dir", default=None, help="UI build to serve (default: frontend/dist if built)")
    p.add_argument("--no-ui", action="store_true", help="do not serve frontend/dist even when built")
    p.add_argument("--no-migrate", action="store_true", help="skip the schema upgrade")
    p.add_argument("--reload", action="store_true", help="restart on code changes (development)")
    p.add_argument("--workers", type=int, default=None,
                   help="API processes (default: ITERS_API_WORKERS, else one per CPU up to 4; 1 for in-memory SQLite)")
    p.add_argument("--log-level", default="info")
    p.set_defaults(func=cmd_serve)

    m = subparsers.add_parser("migrate", help="bring the database schema up to date")
    m.add_argument("--database-url", default=None, help="overrides ITERS_DATABASE_URL")
    m.set_defaults(func=cmd_migrate)

    u = subparsers.add_parser("user", help="create a user or give one a new bearer token (printed once)")
    u.add_argument("action", choices=("create", "token"))
    u.add_argument("name")
    u.add_argument("--database-url", default=None, help="overrides ITERS_DATABASE_URL")
    u.set_defaults(func=cmd_user)
