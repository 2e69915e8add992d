"""iterations: when a phase task could not be sent, in a column of its own

``timings.enqueue_failed_at`` (an ISO time written when the broker was down, cleared once the task was
sent) is control state of the claim protocol, not a measured time: it moves to the nullable
``iterations.enqueue_failed_at`` with what existing iterations hold.

Revision ID: 0010
Revises: 0009
Create Date: 2027-01-10 09:00:00
"""
from __future__ import annotations

import json
from datetime import datetime, timezone

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

from iters.store.migrations.batch import batch_kwargs

revision = '0010'
down_revision = '0009'
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql')
KEY = "enqueue_failed_at"


def _iterations() -> sa.TableClause:
    return sa.table("iterations", sa.column("id", sa.Integer), sa.column("timings", JSON),
                    sa.column(KEY, sa.DateTime(timezone=True)))


def _timings(value: object) -> dict:
    return dict((json.loads(value) if isinstance(value, str) else value) or {})


def _utc(value: datetime) -> datetime:
    """``value`` in UTC (a naive one is UTC already)."""
    return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)


def _stored(value: datetime, dialect: str) -> datetime:
    """How the models' ``UTCDateTime`` stores a UTC time: naive on SQLite, aware elsewhere."""
    return value.replace(tzinfo=None) if dialect == "sqlite" else value


def upgrade() -> None:
    with op.batch_alter_table("iterations", **batch_kwargs()) as batch:
        batch.add_column(sa.Column(KEY, sa.DateTime(timezone=True), nullable=True))
    bind = op.get_bind()
    its = _iterations()
    for row in bind.execute(sa.select(its.c.id, its.c.timings)).all():
        timings = _timings(row.timings)
        if KEY not in timings:
            continue
        raw = timings.pop(KEY)
        try:
            failed_at = _stored(_utc(datetime.fromisoformat(str(raw))), bind.dialect.name) if raw else None
        except ValueError:  # not a time: the failure is still noted, as of now
            failed_at = _stored(datetime.now(timezone.utc), bind.dialect.name)
        bind.execute(its.update().where(its.c.id == row.id).values(timings=timings, **{KEY: failed_at}))


def downgrade() -> None:
    bind = op.get_bind()
    its = _iterations()
    for row in bind.execute(sa.select(its.c.id, its.c.timings, its.c[KEY]).where(its.c[KEY].is_not(None))).all():
        timings = {**_timings(row.timings), KEY: _utc(row.enqueue_failed_at).isoformat()}
        bind.execute(its.update().where(its.c.id == row.id).values(timings=timings))
    with op.batch_alter_table("iterations", **batch_kwargs()) as batch:
        batch.drop_column(KEY)
