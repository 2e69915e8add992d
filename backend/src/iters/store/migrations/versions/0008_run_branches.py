"""runs.parent_run_id, runs.forked_from_iteration, runs.branch_kind: branches of the feedback

A fork of run P at iteration i is a new run whose history up to i is a copy of P's (agent, feedback
buffer, R_s, summaries and the marks of earlier iterations) and whose marks from i on are its own.
A revert of P to i keeps P's later iterations as such a branch (``branch_kind`` ``revert``) and gives P
back its state at i. Existing runs are roots (all three null). Deleting a parent leaves its branches.

Revision ID: 0008
Revises: 0007
Create Date: 2027-01-07 09:00:00
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from iters.store.migrations.batch import batch_kwargs

revision = '0008'
down_revision = '0007'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("runs", **batch_kwargs()) as batch:
        batch.add_column(sa.Column("parent_run_id", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("forked_from_iteration", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("branch_kind", sa.String(16), nullable=True))
        batch.create_foreign_key("fk_runs_parent_run_id_runs", "runs", ["parent_run_id"], ["id"],
                                 ondelete="SET NULL")
        batch.create_index("ix_runs_parent_run_id", ["parent_run_id"])


def downgrade() -> None:
    with op.batch_alter_table("runs", **batch_kwargs()) as batch:
        batch.drop_index("ix_runs_parent_run_id")
        batch.drop_constraint("fk_runs_parent_run_id_runs", type_="foreignkey")
        batch.drop_column("branch_kind")
        batch.drop_column("forked_from_iteration")
        batch.drop_column("parent_run_id")
