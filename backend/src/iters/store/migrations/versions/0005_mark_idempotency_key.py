"""marks.idempotency_key and marks.idempotency_hash: a retried mark POST is answered, not stored twice

A client may send ``Idempotency-Key`` with a new mark; the key and a digest of the request body are
stored with the mark, unique per iteration, so that the same request sent again (a retry after a lost
answer) returns that mark instead of adding another. Existing marks have no key.

Revision ID: 0005
Revises: 0004
Create Date: 2027-01-05 09:00:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Nullable columns and an index: plain ALTER TABLE on SQLite too (the table keeps AUTOINCREMENT).
    op.add_column("marks", sa.Column("idempotency_key", sa.String(200), nullable=True))
    op.add_column("marks", sa.Column("idempotency_hash", sa.String(64), nullable=True))
    op.create_index("uq_marks_iteration_idempotency_key", "marks", ["iteration_id", "idempotency_key"],
                    unique=True)


def downgrade() -> None:
    op.drop_index("uq_marks_iteration_idempotency_key", table_name="marks")
    if op.get_bind().dialect.name == "sqlite":
        with op.batch_alter_table("marks", table_kwargs={"sqlite_autoincrement": True}) as batch:
            batch.drop_column("idempotency_hash")
            batch.drop_column("idempotency_key")
    else:
        op.drop_column("marks", "idempotency_hash")
        op.drop_column("marks", "idempotency_key")
