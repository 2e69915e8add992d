"""runs.params: every parameter a run trains with, stored on the run

Until now some of a run's parameters came from the worker's environment variables, not from the run.
Existing runs get what they ran with: their k, n, m, l, p, lambda, seed, DQN and env kwargs and simulated
user from their columns; the worker's defaults of the time for the rest (R_s refit ``full`` on raw
inputs, B⁽⁰⁾ windows of every length, 100 evaluation and 50 summary episodes, replay relabelling and a
greedy summary on), and the environment's values where the worker took the environment's (B⁽⁰⁾
episodes and policy, rule scope, noise). ``n_envs`` is left out for Highway, whose default depended on
the worker's CPUs: its first checkpoint records the number the run uses.

Revision ID: 0007
Revises: 0006
Create Date: 2027-01-06 09:00:00
"""
from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

from iters.store.migrations.batch import batch_kwargs
from sqlalchemy.dialects import postgresql

revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=sa.Text()), 'postgresql')

# what the worker used for every run before the run held its parameters
OLD_WORKER = {"rs_fit": "full", "rs_scale_inputs": False, "b0_windows": "all", "eval_episodes": 100,
              "summary_episodes": 50, "relabel": True, "deterministic_summary": True}
# the environments' values of the time, for what the worker took from the environment
ENV_VALUES = {
    "gridworld": {"b0_episodes": 100, "b0_policy": "random", "rule_scope": "marked", "noise_std": 0.001,
                  "n_envs": 1},
    "inventory": {"b0_episodes": 2000, "b0_policy": "random", "rule_scope": "window", "noise_std": 0.001,
                  "n_envs": 1},
    "highway": {"b0_episodes": 1000, "b0_policy": "m_env", "rule_scope": "marked", "noise_std": 0.001},
}
OTHER_ENV = {"b0_episodes": 100, "b0_policy": "random", "rule_scope": "marked", "noise_std": 0.001, "n_envs": 1}


def _json(value: object) -> object:
    return json.loads(value) if isinstance(value, str) else value


def params_of(row: sa.Row) -> dict:
    """The parameters an existing run trained with."""
    return {"env": row.env, "env_kwargs": _json(row.env_kwargs) or {}, "k": row.k, "n": row.n, "m": row.m,
            "l": row.l, "p": row.p, "lmbda": row.lmbda, "seed": row.seed, "dqn": _json(row.dqn) or {},
            "simulated_user": row.simulated_user or "default", **ENV_VALUES.get(row.env, OTHER_ENV), **OLD_WORKER}


def upgrade() -> None:
    with op.batch_alter_table("runs", **batch_kwargs()) as batch:
        batch.add_column(sa.Column("params", JSON, nullable=True))
    bind = op.get_bind()
    runs = sa.table("runs", sa.column("id", sa.Integer), sa.column("params", JSON))
    rows = bind.execute(sa.text("SELECT id, env, env_kwargs, k, n, m, l, p, lmbda, seed, dqn, simulated_user "
                                "FROM runs")).all()
    for row in rows:
        bind.execute(runs.update().where(runs.c.id == row.id).values(params=params_of(row)))
    with op.batch_alter_table("runs", **batch_kwargs()) as batch:
        batch.alter_column("params", existing_type=JSON, nullable=False)


def downgrade() -> None:
    with op.batch_alter_table("runs", **batch_kwargs()) as batch:
        batch.drop_column("params")
