"""Environment plug-ins: env_checker, hand-checked rewards, metrics, registry contract."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from iters.core.envs import UnknownTaskError, get_task, list_tasks, register_task
from iters.core.envs.generic import task_from_gym
from iters.core.envs.gridworld import GridWorldEnv
from iters.core.envs.inventory import InventoryEnv
from iters.core.spec import TaskSpec, Trajectory

DEFAULT_KEYS = {"k", "n", "m", "l", "p", "lmbda", "lambdas", "gamma", "noise_std", "b0_episodes",
                "b0_policy", "dqn", "env_kwargs"}


def rollout(env, actions, seed=0, reset_options=None):
    """Run ``actions``; return a Trajectory built like the summary does (states via state_of)."""
    obs, info = env.reset(seed=seed, options=reset_options)
    states, frames, acts, r_env, r_true = [obs], [info["frame"]], [], [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        states.append(obs), frames.append(info["frame"]), acts.append(a)
        r_env.append(r), r_true.append(info["r_true"])
        if term or trunc:
            break
    return states, np.array(acts), np.array(r_env, float), np.array(r_true, float), frames, term, trunc


def as_traj(task, states, acts, r_env, r_true, frames):
    s = np.stack([task.state_of(o) for o in states]).astype(np.float32)
    return Trajectory(s, acts, r_env, r_true, r_env.copy(), frames, {})


@pytest.mark.parametrize("name", ["gridworld", "inventory", "cartpole", "highway"])
def test_env_checker_and_info_contract(name):
    task = get_task(name)
    env = task.make_env()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    json.dumps(info["frame"])
    assert task.state_of(obs).shape == (task.n_features,)
    assert task.state_of(obs).dtype == np.float32
    np.testing.assert_array_equal(info["state"], task.state_of(obs))
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    np.testing.assert_array_equal(info["state"], task.state_of(obs))
    assert isinstance(info["r_true"], float)
    assert math.isnan(info["r_true"]) != task.has_true_reward
    json.dumps(info["frame"])
    assert env.action_space.n == task.n_actions
    env.close()


def test_task_specs_complete():
    names = [t.name for t in list_tasks()]
    assert names[:4] == ["gridworld", "inventory", "highway", "cartpole"]
    expected_window = {"gridworld": 36, "inventory": 16, "highway": 36}
    for t in list_tasks():
        assert DEFAULT_KEYS <= set(t.defaults), t.name
        assert t.defaults["dqn"]["policy_kwargs"]["net_arch"] == [256, 256]
        assert t.defaults["dqn"]["gamma"] == t.defaults["gamma"]
        assert t.defaults["lmbda"] in t.defaults["lambdas"]
        assert t.renderer in {"gridworld", "highway", "inventory", "table"}
        assert t.primary_metric is not None
        assert all(f.low <= f.high and np.isfinite([f.low, f.high]).all() for f in t.features)
        json.dumps(t.defaults)
        if t.name in expected_window:
            assert t.window_size(t.defaults["l"]) == expected_window[t.name]
            assert t.simulated_user is not None and t.has_true_reward
    assert get_task("highway").defaults["b0_policy"] == "m_env"
    assert get_task("gridworld").defaults["k"] == 20000


def test_defaults_are_copies():
    get_task("gridworld").defaults["k"] = 1
    assert get_task("gridworld").defaults["k"] == 20000


def test_unknown_task_lists_known_names():
    with pytest.raises(UnknownTaskError, match="gridworld.*highway.*inventory") as e:
        get_task("nope")
    assert isinstance(e.value, KeyError)


def test_register_task_plugin():
    spec = task_from_gym("acrobot_test", "Acrobot-v1")
    register_task(spec)
    assert get_task("acrobot_test").n_features == 6
    with pytest.raises(ValueError, match="already registered"):
        register_task(spec)


def test_generic_env_kwargs_schema_reaches_the_spec_and_names_real_kwargs():
    spec = task_from_gym("cartpole_schema", "CartPole-v1", env_kwargs={"sutton_barto_reward": False},
                         env_kwargs_schema={"sutton_barto_reward": {"type": "boolean"}})
    assert spec.env_kwargs_schema == {"sutton_barto_reward": {"type": "boolean"}}
    with pytest.raises(ValueError, match="env_kwargs_schema names max_episode_steps"):
        task_from_gym("cartpole_bad", "CartPole-v1", env_kwargs_schema={"max_episode_steps": {"minimum": 1}})


def test_generic_rejects_continuous_actions():
    with pytest.raises(ValueError, match="Discrete action space"):
        task_from_gym("pend", "Pendulum-v1")


def test_generic_clips_infinite_bounds():
    t = get_task("cartpole")
    assert t.features[1].high == 10.0 and t.features[1].low == -10.0
    assert t.features[0].high == pytest.approx(4.8)


def test_registry_import_is_light():
    code = ("import sys, iters.core.envs.registry as r; r.list_tasks(); "
            "import iters.core.simulated_users; "
            "bad = [m for m in ('torch', 'highway_env', 'stable_baselines3') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


def test_gym_ids_registered():
    import gymnasium as gym

    import iters.core.envs  # noqa: F401
    env = gym.make("iters/GridWorld-v0")
    assert env.reset(seed=0)[0].shape == (5,)
    assert gym.make("iters/Inventory-v0").reset(seed=0)[0].shape == (1,)
    hw = gym.make("iters/Highway-v0")
    obs, info = hw.reset(seed=0)
    assert obs.shape == (5, 5) and "frame" in info
    assert "r_true" in hw.step(1)[4]
    hw.close()


# ---------------------------------------------------------------- GridWorld
def _place(env: GridWorldEnv, agent, goal, orient):
    env._agent, env._goal, env._orient = np.array(agent), np.array(goal), orient


def test_gridworld_start_far_from_goal():
    env = GridWorldEnv()
    for seed in range(200):
        o, _ = env.reset(seed=seed)
        assert abs(o[0] - o[2]) >= 2 and abs(o[1] - o[3]) >= 2


def test_gridworld_rewards_hand_checked():
    env = GridWorldEnv()
    env.reset(seed=0)
    _place(env, (0, 0), (2, 0), 1)  # facing east, goal two cells east
    o, r, term, _, info = env.step(1)  # turn: R_env 0, R_true -1
    assert (r, info["r_true"], term, o[4]) == (0.0, -1.0, False, 2)
    env._orient = 1
    o, r, term, _, info = env.step(0)  # forward to (1,0)
    assert (r, info["r_true"], term) == (-1.0, -1.0, False) and list(o[:2]) == [1, 0]
    o, r, term, _, info = env.step(0)  # reaches goal
    assert (r, info["r_true"], term) == (1.0, 1.0, True)
    assert info["frame"]["at_goal"] and info["frame"]["agent"] == [2, 0]


def test_gridworld_wall_keeps_position():
    env = GridWorldEnv()
    env.reset(seed=0)
    _place(env, (0, 4), (4, 0), 3)  # west at the left wall
    o, r, *_ = env.step(0)
    assert list(o[:2]) == [0, 4] and r == -1.0


def test_gridworld_always_turn_true_reward_is_minus_51():
    task = get_task("gridworld")
    env = task.make_env()
    states, acts, r_env, r_true, frames, term, trunc = rollout(env, [1] * 100, seed=5)
    assert r_true.sum() == -51 and r_env.sum() == 0 and len(acts) == 51 and trunc and not term
    m = task.metrics(as_traj(task, states, acts, r_env, r_true, frames))
    assert m == {"goal": 0.0, "steps": 51.0, "turns": 51.0}


def test_gridworld_metrics_goal():
    task = get_task("gridworld")
    env = task.make_env()
    env.reset(seed=0)
    _place(env, (0, 0), (2, 2), 2)  # south
    obs0 = env._obs()
    states, acts = [obs0], []
    for a in [0, 0, 1, 1, 1, 0, 0]:  # down 2, turn to west→north→east, right 2
        o, r, term, trunc, info = env.step(a)
        states.append(o), acts.append(a)
    assert term
    traj = Trajectory(np.stack(states), np.array(acts), np.zeros(7), np.zeros(7), np.zeros(7))
    assert task.metrics(traj) == {"goal": 1.0, "steps": 7.0, "turns": 3.0}


# ---------------------------------------------------------------- Inventory
class FixedDemand:
    def __init__(self, demands):
        self.d = list(demands)

    def poisson(self, _mean):
        return self.d.pop(0)


def test_inventory_rewards_hand_checked():
    env = InventoryEnv(initial_stock=0)
    env.reset(seed=0)
    env._np_random = FixedDemand([5, 30, 0, 0, 0, 0, 0, 0])
    o, r, _, _, info = env.step(1)  # buy 10, demand 5: sold 5 → 10 - 10 = 0
    assert (o[0], r, info["r_true"]) == (5, 0.0, 0.0)
    o, r, _, _, info = env.step(2)  # stock 25, demand 30: sold 25, unmet 5 → 50 - 20 - 5
    assert (o[0], r, info["frame"]["unmet"]) == (0, 25.0, 5)
    rs = []
    for a in [4, 4, 1, 1, 1, 0]:  # 7 days: orders on days 1-6 (6 orders) → penalty from day 6 on
        o, r, _, _, info = env.step(a)
        rs.append((r, info["r_true"]))
    # day3 buy 40 (stock 40), day4 buy 40 → 80 capped at 50 (paid 40)
    assert rs[0] == (-40.0, -40.0) and o[0] == 50
    assert rs[1][0] == -40.0 and rs[3][1] == rs[3][0] - 10  # 6th order in 6 days → −10
    assert rs[5] == (0.0, -10.0)  # day 8: no order, but 6 orders in days 2..8
    assert env._np_random.d == []


def test_inventory_episode_length_metrics_and_carry():
    task = get_task("inventory")
    env = task.make_env(initial_stock=0)
    states, acts, r_env, r_true, frames, term, trunc = rollout(env, [1] * 20, seed=1)
    assert len(acts) == 15 and trunc and not term  # reference: 14 + 1 days
    assert np.sum(r_true) == pytest.approx(np.sum(r_env) - 100)  # days 6..15 have > 5 orders
    m = task.metrics(as_traj(task, states, acts, r_env, r_true, frames))
    assert m["frequent_orders"] == 10 and m["orders"] == 15 and m["bought"] == 150
    assert m["sold"] == sum(f["sold"] for f in frames[1:])
    assert m["unmet"] == sum(f["unmet"] for f in frames[1:])
    final = states[-1][0]
    assert env.reset()[0][0] == final  # finished episode → stock carries over (reference)
    env.step(0)
    assert env.reset()[0][0] == 0  # unfinished → fresh start
    assert env.reset(options={"stock": 7})[0][0] == 7


def test_inventory_reference_sanity():
    """Ordering 10 daily ≈ 41 true reward, ordering 20 every other day ≈ 140 (reference figures)."""
    env = InventoryEnv()
    env.reset(seed=0)

    def mean_true(policy, episodes=300):
        tot = []
        for _ in range(episodes):
            env.reset()
            t, day, trunc = 0.0, 0, False
            while not trunc:
                _, _, _, trunc, info = env.step(policy(day))
                t, day = t + info["r_true"], day + 1
            tot.append(t)
        return float(np.mean(tot[20:]))

    assert 35 < mean_true(lambda d: 1) < 55
    assert 125 < mean_true(lambda d: 2 if d % 2 == 0 else 0) < 150


def test_inventory_bad_input():
    with pytest.raises(ValueError, match="initial_stock"):
        InventoryEnv(initial_stock=99)
    env = InventoryEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="0..4"):
        env.step(7)


# ---------------------------------------------------------------- Highway
def test_highway_few_steps_frame_and_true_reward():
    task = get_task("highway")
    env = task.make_env()
    u = env.unwrapped
    assert u.config["lanes_count"] == 4 and u.config["right_lane_reward"] == 0
    assert u.config["observation"]["vehicles_count"] == 5
    states, acts, r_env, r_true, frames, term, trunc = rollout(env, [0, 2, 0, 2, 0, 2], seed=1)
    assert not term and len(acts) == 6  # seed 1: zig-zag without a crash
    f = frames[-1]
    assert f["lanes_count"] == 4 and f["lane_width"] == pytest.approx(4.0)
    assert sum(v["is_ego"] for v in f["vehicles"]) == 1
    assert {"x", "y", "vx", "vy", "heading", "lane", "is_ego", "crashed"} <= set(f["vehicles"][0])
    traj = as_traj(task, states, acts, r_env, r_true, frames)
    ys = traj.states[:, 2]
    changes = np.abs(np.diff(ys)) > 0.1
    # R_true = R_env − 0.8 exactly where ≥3 of the last 5 steps changed lane
    trailing = np.array([changes[max(0, t - 4): t + 1].sum() for t in range(len(changes))])
    np.testing.assert_allclose(r_true, r_env - 0.8 * (trailing >= 3))
    m = task.metrics(traj)
    assert m["lane_changes"] == changes.sum() and 0 <= m["collision"] <= 1 and m["mean_speed"] > 0
    assert changes.sum() == 6 and (r_true < r_env).sum() == 4  # penalised from the 3rd change on
    env.close()


def test_highway_metrics_from_arrays():
    task = get_task("highway")
    y = np.array([0, .25, .5, .5, .25, .25, .25, .25, .5, .5, .5])
    s = np.zeros((11, 5), np.float32)
    s[:, 2], s[:, 3] = y, 0.3125
    traj = Trajectory(s, np.ones(10, int), np.full(10, 0.9), np.zeros(10), np.zeros(10))
    m = task.metrics(traj)
    # changes at steps 0,1,3,7 → 5-step windows s=0..5: 3,2,1,2,1,1
    assert m["lane_changes"] == 4 and m["lane_changes_per_window"] == pytest.approx(10 / 6)
    assert m["mean_speed"] == pytest.approx(25.0) and m["collision"] == 0.0
    traj.env_rewards[-1] = 0.2  # crash step (no frames recorded): detected from R_env
    assert task.metrics(traj)["collision"] == 1.0


def test_highway_crash_detected_without_frames():
    task = get_task("highway")
    env = task.make_env()
    states, acts, r_env, r_true, frames, term, trunc = rollout(env, [0, 2, 0, 2, 1, 1], seed=0)
    assert term and frames[-1]["crashed"]  # seed 0: this zig-zag crashes at step 2
    with_frames = as_traj(task, states, acts, r_env, r_true, frames)
    without = as_traj(task, states, acts, r_env, r_true, [])
    assert task.metrics(with_frames)["collision"] == task.metrics(without)["collision"] == 1.0
    env.close()
