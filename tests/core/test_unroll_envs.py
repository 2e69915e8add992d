"""An unroll stepped in env processes gives the same trajectories as one stepped in this process."""
from __future__ import annotations

import numpy as np
import pytest

from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.reward_model import new_reward_model
from iters.core.summary import random_act, unroll
from iters.core.unroll_envs import LocalSlots, ProcessSlots, make_slots


def _same(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.info == y.info
        np.testing.assert_array_equal(x.states, y.states)
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.env_rewards, y.env_rewards)
        np.testing.assert_array_equal(x.true_rewards, y.true_rewards)
        np.testing.assert_array_equal(x.train_rewards, y.train_rewards)
        assert x.frames == y.frames


@pytest.mark.parametrize("env,episodes", [("gridworld", 7), ("inventory", 5), ("highway", 3)])
def test_processes_give_the_same_trajectories(env: str, episodes: int) -> None:
    task = get_task(env)
    codec = WindowCodec(task, 5)
    rs = new_reward_model(codec.size, "incremental", seed=0)  # untrained: nonzero R_s in the train rewards
    runs = [unroll(task, {}, random_act(task.n_actions, 3), episodes, 11, codec, rs, 0.5, n_envs=4,
                   max_steps=40, processes=p) for p in (1, 2, 3)]
    assert [t.info["episode_seed"] for t in runs[0]] == list(range(11, 11 + episodes))
    assert any(np.any(t.train_rewards != t.env_rewards) for t in runs[0])  # R_s shaped them
    _same(runs[0], runs[1])
    _same(runs[0], runs[2])


def test_slots_spread_over_processes_and_stop() -> None:
    task = get_task("gridworld")
    factories = [lambda: task.make_env() for _ in range(3)]
    assert isinstance(make_slots(factories, 1), LocalSlots)
    assert isinstance(make_slots(factories[:1], 4), LocalSlots)  # one slot: nothing to spread

    from iters.core.summary import _SlotEnv

    slots = make_slots([_SlotEnv(task, {}, 5, None, 0.0, i) for i in range(3)], 2, start_method="forkserver")
    assert isinstance(slots, ProcessSlots) and slots.n == 2
    try:
        obs = slots.reset_many([(2, 5), (0, 5), (1, 6)])
        assert np.array_equal(obs[0][0], obs[1][0])  # the same seed in two slots of two processes
        steps = slots.step_many([(1, 0), (2, 1)])
        assert len(steps) == 2 and all(len(s) == 5 for s in steps)
        assert set(steps[0][4]) <= {"r_env", "r_true", "frame"}
    finally:
        slots.close()
    assert all(not p.is_alive() for p in slots.procs)


def _unroll_in_pool_child(processes: int) -> list:
    import multiprocessing

    assert multiprocessing.current_process().daemon
    task = get_task("inventory")
    return unroll(task, {}, random_act(task.n_actions, 1), 3, 5, 5, n_envs=2, max_steps=30, processes=processes)


def test_a_celery_pool_child_unrolls_in_env_processes() -> None:
    """A worker's pool child is daemonic; its unroll starts env processes all the same (env_processes.py)."""
    import billiard

    with billiard.Pool(1) as pool:
        in_processes = pool.apply(_unroll_in_pool_child, (2,))
    task = get_task("inventory")
    here = unroll(task, {}, random_act(task.n_actions, 1), 3, 5, 5, n_envs=2, max_steps=30)
    _same(here, in_processes)
