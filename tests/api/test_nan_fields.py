"""Numbers that JSON cannot carry (NaN, ±inf: an odd environment, a diverged R_s) are sent as null, and
the schema says so (``float | None``): the served JSON validates against the response models."""
from __future__ import annotations

import numpy as np
from api_support import World

from iters.api.schemas import TrajectoryList
from iters.core.spec import Trajectory
from iters.store import iterations as it_repo

API = "/api/v1"


def test_non_finite_rewards_and_features_are_null_and_match_the_schema(sqlite_world: World) -> None:
    # SQLite only: PostgreSQL's JSONB refuses NaN/Infinity, and SQLite stores a NaN return as NULL
    # (a NOT NULL column), so such a summary cannot be saved there at all.
    w = sqlite_world
    run = w.create_run()
    T = 4
    states = np.zeros((T + 1, 5), np.float32)
    states[1, 0] = np.nan
    traj = Trajectory(states=states, actions=np.zeros(T, np.int64), env_rewards=np.array([-1.0, -1.0, -np.inf, -1.0]),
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
