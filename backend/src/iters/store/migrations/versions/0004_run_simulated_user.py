"""runs.simulated_user: which built-in simulated user answers an auto run

An environment can offer more than one scripted user (Inventory: the reference implementation's user,
who looks at the best-ranked summary trajectory, and a stricter one who looks at all of them). Existing
runs keep the environment's default user.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16 01:20:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from iters.store.migrations.batch import batch_kwargs

revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("runs", **batch_kwargs()) as batch:
        batch.add_column(sa.Column("simulated_user", sa.String(100), nullable=False, server_default="default"))


def downgrade() -> None:
    with op.batch_alter_table("runs", **batch_kwargs()) as batch:
        batch.drop_column("simulated_user")
