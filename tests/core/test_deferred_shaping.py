"""Deferred shaping: a chunk whose buffer adds the R_s term in batches learns from the same rewards."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from iters.core import training  # noqa: E402
from iters.core.envs.registry import get_task  # noqa: E402
from iters.core.reward_model import new_reward_model  # noqa: E402
from iters.core.shaping import ShapingReplayBuffer, deferred_shaping, shaped_sum  # noqa: E402

LMBDA = 0.5


def _model(env_name: str, rm, n_envs: int = 1):
    task = get_task(env_name)
    l = int(task.defaults.get("l", 5))
    env = training.make_train_env(task, {}, l, rm, LMBDA, seed=3, n_envs=n_envs)
    kw = {"buffer_size": 500, "learning_starts": 50}
    return task, env, training.build_model(task, env, seed=0, dqn_kwargs=kw)


def _rm(task):
    rm = new_reward_model(task.window_size(int(task.defaults.get("l", 5))), "incremental", seed=1)
    return rm


@pytest.mark.parametrize("env_name", ["gridworld", "inventory"])
def test_stored_rewards_are_r_env_plus_shaping(env_name: str) -> None:
    task = get_task(env_name)
    rm = _rm(task)
    _, env, model = _model(env_name, rm)
    try:
        training.train_chunk(model, 300, 1)  # 300 rows, the last ones flushed on exit
        buf = model.replay_buffer
        assert isinstance(buf, ShapingReplayBuffer) and not buf._pending
        n = buf.filled()
        want = buf.base_rewards[:n, 0] + np.float32(LMBDA) * shaped_sum(rm, buf.windows[:n, 0], buf.n_valid[:n, 0])
        np.testing.assert_allclose(buf.rewards[:n, 0], want, rtol=1e-5, atol=1e-6)
        assert np.abs(buf.rewards[:n, 0] - buf.base_rewards[:n, 0]).max() > 0  # the R_s term is there
        assert model.get_env().get_attr("defer")[0] is False  # the wrapper shapes eagerly again outside a chunk
    finally:
        env.close()


def test_deferred_rewards_equal_the_eager_ones_on_the_same_transitions(monkeypatch) -> None:
    """Random actions only (learning_starts beyond the chunk): both buffers hold the same transitions; the
    eager wrapper's numpy forward and the buffer's batched one agree to float precision (not bitwise, so
    a learning DQN's greedy actions may part after a while)."""
    task = get_task("inventory")
    rm = _rm(task)
    l = int(task.defaults.get("l", 5))
    models = []
    for defer in (False, True):
        env = training.make_train_env(task, {}, l, rm, LMBDA, seed=3)
        model = training.build_model(task, env, seed=0, dqn_kwargs={"buffer_size": 500, "learning_starts": 10_000})
        if not defer:
            monkeypatch.setattr(training, "deferred_shaping", _no_defer)
        training.train_chunk(model, 400, 1)
        monkeypatch.undo()
        models.append(model)
    a, b = (m.replay_buffer for m in models)
    np.testing.assert_array_equal(a.actions[:400], b.actions[:400])
    np.testing.assert_array_equal(a.base_rewards[:400], b.base_rewards[:400])
    np.testing.assert_allclose(a.rewards[:400], b.rewards[:400], rtol=1e-5, atol=1e-5)
    assert np.abs(b.rewards[:400] - b.base_rewards[:400]).max() > 0


def test_a_row_waiting_for_its_shaping_is_shaped_before_it_is_sampled() -> None:
    task = get_task("gridworld")
    rm = _rm(task)
    _, env, model = _model("gridworld", rm)
    try:
        training.train_chunk(model, 100, 1)
        buf = model.replay_buffer
        with deferred_shaping(model):
            model.learn(3, reset_num_timesteps=False)  # a few deferred rows
            assert buf._pending
            last = buf._pending[-1]
            unshaped = float(buf.rewards[last, 0])
            buf.sample(4)  # a batch that may miss them leaves them waiting ...
            buf._get_samples(np.array([last]))  # ... one that reads a waiting row shapes them all first
            assert not buf._pending and float(buf.rewards[last, 0]) != unshaped
    finally:
        env.close()


def test_a_deferred_row_without_an_r_s_is_an_error_not_a_silent_r_env() -> None:
    task = get_task("gridworld")
    rm = _rm(task)
    _, env, model = _model("gridworld", rm)
    try:
        model.get_env().set_attr("defer", True)  # the env defers but nobody told the buffer
        with pytest.raises(RuntimeError, match="deferred_shaping"):
            model.learn(5, reset_num_timesteps=False)
    finally:
        env.close()


from contextlib import contextmanager  # noqa: E402


@contextmanager
def _no_defer(model):
    yield
