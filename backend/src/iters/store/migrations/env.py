"""Alembic environment: runs migrations on the URL given by ``upgrade_db`` (or ITERS_DATABASE_URL)."""
from __future__ import annotations

from alembic import context

from iters.store.db import make_engine
from iters.store.models import Base

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = config.get_main_option("sqlalchemy.url")
    if not url:
        from iters.settings import get_settings

        url = get_settings().database_url
    return url


def run_migrations_offline() -> None:
    context.configure(url=_url(), target_metadata=target_metadata, literal_binds=True,
                      render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = make_engine(_url())
    try:
        with engine.connect() as conn:
            sqlite = conn.dialect.name == "sqlite"
            if sqlite:
                # SQLite's table-rebuild procedure: foreign keys off (a DROP TABLE would otherwise
                # cascade-delete the child rows), set outside any transaction (a no-op inside one),
                # checked before the commit.
                conn.connection.dbapi_connection.execute("PRAGMA foreign_keys=OFF")
            try:
                context.configure(connection=conn, target_metadata=target_metadata, render_as_batch=True)
                with context.begin_transaction():
                    context.run_migrations()
                    if sqlite:
                        broken = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                        if broken:
                            raise RuntimeError(f"foreign keys broken by the migration: {broken[:10]}")
                conn.commit()
            finally:
                if sqlite:
                    conn.connection.dbapi_connection.execute("PRAGMA foreign_keys=ON")
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
