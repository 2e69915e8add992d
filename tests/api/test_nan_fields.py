"""Numbers that JSON cannot carry (NaN, ±inf: an odd environment, a diverged R_s) are sent as null, and
the schema says so (``float | None``): the served JSON validates against the response models."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from api_support import World

from iters.api.schemas import TrajectoryList
from iters.core.spec import Trajectory
from iters.store import iterations as it_repo

API = "/api/v1"


def test_non_finite_rewards_and_features_are_null_and_match_the_schema(world: World) -> None:
    """Stored as null on both databases (PostgreSQL's JSONB refuses NaN/Infinity; SQLite turns a NaN
    into NULL), so a diverged environment does not fail the iteration at save time."""
    w = world
    run = w.create_run()
    T = 4
    states = np.zeros((T + 1, 5), np.float32)
    states[1, 0] = np.nan
    traj = Trajectory(states=states, actions=np.zeros(T, np.int64), env_rewards=np.array([-1.0, -1.0, np.nan, -1.0]),
                      true_rewards=np.full(T, np.nan), train_rewards=np.array([-1.0, np.inf, -1.0, -1.0]),
                      frames=[{}] * (T + 1))
    with w.sessions() as s:
        it_repo.ensure_iteration(s, run["id"], 1)
        it_repo.save_summary(s, run["id"], 1, [traj])
        it_repo.set_iteration_status(s, run["id"], 1, "awaiting_feedback")
    r = w.client.get(f"{API}/runs/{run['id']}/iterations/1/trajectories")
    assert r.status_code == 200, r.text
    body = r.json()
    TrajectoryList.model_validate(body)
    t = body["items"][0]
    assert t["train_return"] is None and t["env_return"] is None and t["true_return"] is None
    assert t["steps"][1]["train_reward"] is None and t["steps"][2]["env_reward"] is None
    assert t["steps"][0]["train_reward"] == -1.0 and t["steps"][1]["features"]["agent_x"] is None


def test_run_parameters_must_be_finite(world: World) -> None:
    """A JSON body may carry NaN/Infinity: a run parameter must not be stored as one (and sent back as null)."""
    cases = [
        ('{"env": "gridworld", "dqn": {"learning_rate": NaN}}', "dqn.learning_rate"),
        ('{"env": "gridworld", "dqn": {"gamma": Infinity}}', "dqn.gamma"),
        ('{"env": "inventory", "env_kwargs": {"demand_mean": NaN}}', "env_kwargs.demand_mean"),
        ('{"env": "gridworld", "lmbda": NaN}', "lmbda"),
    ]
    for body, field in cases:
        r = world.client.post(f"{API}/runs", content=body, headers={"content-type": "application/json"})
        assert r.status_code == 422, (body, r.text)
        assert r.json()["field"] == field, (body, r.json())
    assert world.client.get(f"{API}/runs").json()["total"] == 0


def test_migration_0003_keeps_stored_trajectories_and_sqlite_autoincrement(sqlite_world: World,
                                                                           sqlite_url: str) -> None:
    """Down to 0002 and up again: the rebuilt trajectories table keeps its rows and AUTOINCREMENT."""
    from sqlalchemy import text

    from iters.store.db import make_engine
    from iters.store.migrate import downgrade_db, upgrade_db

    w = sqlite_world
    run = w.create_run()
    T = 3
    traj = Trajectory(states=np.zeros((T + 1, 5), np.float32), actions=np.zeros(T, np.int64),
                      env_rewards=np.array([-1.0, np.nan, 0.0]), true_rewards=None,
                      train_rewards=np.array([-1.0, -1.0, -0.5]), frames=[{}] * (T + 1))
    with w.sessions() as s:
        it_repo.ensure_iteration(s, run["id"], 1)
        it_repo.save_summary(s, run["id"], 1, [traj])
    w.engine.dispose()
    downgrade_db(sqlite_url, "0002")  # NOT NULL again: the null return becomes 0, the row stays
    upgrade_db(sqlite_url)
    engine = make_engine(sqlite_url)
    with engine.connect() as c:
        assert c.execute(text("SELECT env_return, train_return, length FROM trajectories")).all() == [(0.0, -2.5, 3)]
        ddl = c.execute(text("SELECT sql FROM sqlite_master WHERE name = 'trajectories'")).scalar()
        assert "AUTOINCREMENT" in ddl.upper()
    engine.dispose()
