"""never reuse ids on SQLite (runs can be deleted)

SQLite gives a new row ``max(id) + 1``, so once runs can be deleted the next run would get the id
of a deleted one -- and with it that run's artifact directory (``run_<id>``: B⁽⁰⁾, checkpoints,
summaries) and, for iterations, the API's cache keys and ETags. ``AUTOINCREMENT`` makes SQLite
remember the largest id ever used, as PostgreSQL's sequences do (nothing to do there).

The tables are rebuilt (SQLite cannot alter a primary key); ``env.py`` runs migrations on SQLite
with foreign keys off, as SQLite's documented table-rebuild procedure asks (a ``DROP TABLE`` with
foreign keys on would cascade-delete the child rows), and checks them before committing.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14 04:00:00
"""
from __future__ import annotations

from alembic import op

revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None

# Parents first; marks reference trajectories and iterations, trajectories reference iterations.
TABLES = ("runs", "iterations", "trajectories", "marks")


def _rebuild(autoincrement: bool) -> None:
    bind = op.get_bind()
    if bind.dialect.name != "sqlite":
        return
    if bind.exec_driver_sql("PRAGMA foreign_keys").scalar():
        raise RuntimeError("migration 0002 rebuilds tables and must run with SQLite foreign keys off "
                           "(use iters.store.migrate.upgrade_db, whose env.py does that)")
    for table in TABLES:
        with op.batch_alter_table(table, recreate="always",
                                  table_kwargs={"sqlite_autoincrement": autoincrement}):
            pass


def upgrade() -> None:
    _rebuild(True)


def downgrade() -> None:
    _rebuild(False)
