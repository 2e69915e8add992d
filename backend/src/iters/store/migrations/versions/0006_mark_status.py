"""marks.status and marks.reason: a mark the worker could not use is rejected, with what to fix

A mark is ``pending`` until the worker learns from it (``applied``) or finds it unusable (``rejected``,
``reason`` set; the iteration goes back to awaiting feedback instead of the run failing). Marks of
iterations that are already done were applied.

Revision ID: 0006
Revises: 0005
Create Date: 2027-01-05 10:00:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from iters.store.migrations.batch import batch_kwargs

revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("marks", **batch_kwargs()) as batch:
        batch.add_column(sa.Column("status", sa.String(16), nullable=False, server_default="pending"))
        batch.add_column(sa.Column("reason", sa.Text(), nullable=True))
    op.execute("UPDATE marks SET status = 'applied' WHERE iteration_id IN "
               "(SELECT id FROM iterations WHERE status = 'done')")


def downgrade() -> None:
    with op.batch_alter_table("marks", **batch_kwargs()) as batch:
        batch.drop_column("reason")
        batch.drop_column("status")
