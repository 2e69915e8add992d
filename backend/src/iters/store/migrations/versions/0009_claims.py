"""iterations: the claim protocol's control state in columns of its own

The claim log (``claims``), the phases that finished (``phases_done``) and the recovery sweep's
re-enqueues (``requeued``) lived in the ``timings`` JSON beside the measured times; they move to their
own columns, with what existing iterations hold. ``claim_token`` was written and never read: dropped.

Revision ID: 0009
Revises: 0008
Create Date: 2027-01-09 09:00:00
"""
from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

from iters.store.migrations.batch import batch_kwargs

revision = '0009'
down_revision = '0008'
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql')
# column -> what an iteration without any holds
CONTROL = {"claims": [], "phases_done": [], "requeued": {}}


def _json(value: object) -> object:
    return json.loads(value) if isinstance(value, str) else value


def _iterations(*columns: str) -> sa.TableClause:
    return sa.table("iterations", sa.column("id", sa.Integer), sa.column("timings", JSON),
                    *(sa.column(c, JSON) for c in columns))


def upgrade() -> None:
    with op.batch_alter_table("iterations", **batch_kwargs()) as batch:
        for name in CONTROL:
            batch.add_column(sa.Column(name, JSON, nullable=True))
    bind = op.get_bind()
    its = _iterations(*CONTROL)
    for row in bind.execute(sa.select(its.c.id, its.c.timings)).all():
        timings = dict(_json(row.timings) or {})
        control = {name: timings.pop(name, empty) for name, empty in CONTROL.items()}
        bind.execute(its.update().where(its.c.id == row.id).values(timings=timings, **control))
    with op.batch_alter_table("iterations", **batch_kwargs()) as batch:
        for name in CONTROL:
            batch.alter_column(name, existing_type=JSON, nullable=False)
        batch.drop_column("claim_token")


def downgrade() -> None:
    with op.batch_alter_table("iterations", **batch_kwargs()) as batch:
        batch.add_column(sa.Column("claim_token", sa.String(length=64), nullable=True))
    bind = op.get_bind()
    its = _iterations(*CONTROL)
    for row in bind.execute(sa.select(its.c.id, its.c.timings, *(its.c[c] for c in CONTROL))).all():
        timings = dict(_json(row.timings) or {})
        for name in CONTROL:
            value = _json(getattr(row, name))
            if value:
                timings[name] = value
        bind.execute(its.update().where(its.c.id == row.id).values(timings=timings))
    with op.batch_alter_table("iterations", **batch_kwargs()) as batch:
        for name in CONTROL:
            batch.drop_column(name)
