"""trajectory returns may be null (not finite)

A diverged custom environment or R_s gives NaN/±inf rewards. JSON (and PostgreSQL's JSONB) cannot
hold them and SQLite stores a NaN as NULL, so the summary of such an iteration could not be saved
and the iteration failed. Non-finite numbers are now stored as null; the return columns allow it.
The API already serves them as ``float | None``.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15 15:40:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None

COLUMNS = ("env_return", "train_return")


def _alter(nullable: bool) -> None:
    bind = op.get_bind()
    if not nullable:
        for col in COLUMNS:  # nothing stored is lost: null returns become 0 before NOT NULL comes back
            op.execute(sa.text(f"UPDATE trajectories SET {col} = 0 WHERE {col} IS NULL"))
    kwargs = {"recreate": "auto"}
    if bind.dialect.name == "sqlite":  # the rebuilt table must keep AUTOINCREMENT (migration 0002)
        kwargs["table_kwargs"] = {"sqlite_autoincrement": True}
    with op.batch_alter_table("trajectories", **kwargs) as batch:
        for col in COLUMNS:
            batch.alter_column(col, existing_type=sa.Float(), nullable=nullable)


def upgrade() -> None:
    _alter(True)


def downgrade() -> None:
    _alter(False)
