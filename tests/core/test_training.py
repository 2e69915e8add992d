"""Chunked DQN: ε decays inside every chunk (also after a load), checkpoints keep the replay buffer."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from iters.core.envs.registry import get_task  # noqa: E402
from iters.core.training import (ChunkEpsilon, ProgressCallback, build_model, exploration_fraction,  # noqa: E402
                                 load_checkpoint, make_shaped_env, save_checkpoint, train_chunk)
import torch  # noqa: E402

TINY = {"policy_kwargs": {"net_arch": [16]}, "learning_starts": 50, "buffer_size": 1000}


class EpsLog(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.eps: list[float] = []

    def _on_step(self) -> bool:
        self.eps.append(float(self.model.exploration_rate))
        return True


def test_chunk_epsilon_follows_the_chunk_not_the_total() -> None:
    sch = ChunkEpsilon(start_step=1000, k=100, fraction=0.5, eps_init=1.0, eps_final=0.05)
    total = 1100  # SB3's _total_timesteps for learn(100, reset_num_timesteps=False) at 1000 steps

    def at(n: int) -> float:
        return sch(1.0 - n / total)
    assert at(1000) == pytest.approx(1.0)
    assert at(1025) == pytest.approx(1.0 - 0.95 * 0.5)
    assert at(1050) == pytest.approx(0.05) and at(1099) == pytest.approx(0.05)
    assert exploration_fraction(1) == pytest.approx(0.79) and exploration_fraction(100) == 0.05


def test_two_chunks_checkpoint_and_resume(tmp_path) -> None:
    task = get_task("gridworld")
    env = make_shaped_env(task, {}, 5, None, 0.0, 0)
    model = build_model(task, env, seed=0, dqn_kwargs=TINY)
    log, calls = EpsLog(), []
    train_chunk(model, 200, 1, [log, ProgressCallback(lambda d, t: calls.append((d, t)), 200, every=100)])
    assert model.num_timesteps == 200 and calls[-1] == (200, 200) and (100, 200) in calls
    # SB3 updates ε after the callbacks of a step, so eps[i] is the value used for step i
    assert log.eps[1] > 0.95 and log.eps[-1] == pytest.approx(0.05)
    save_checkpoint(model, tmp_path / "iter_1", {"iteration": 1})
    meta = json.loads((tmp_path / "iter_1/meta.json").read_text())
    assert meta["num_timesteps"] == 200 and meta["buffer_pos"] == 200

    del model  # drop the process state: everything comes back from disk
    model = load_checkpoint(tmp_path / "iter_1", make_shaped_env(task, {}, 5, None, 0.0, 1))
    assert model.num_timesteps == 200 and model.replay_buffer.pos == 200
    assert np.any(model.replay_buffer.observations[:200] != 0)
    assert model.replay_buffer.n_valid[:200].max() == 5  # windows were stored for relabelling
    log2 = EpsLog()
    train_chunk(model, 200, 2, log2)
    assert model.num_timesteps == 400 and model.replay_buffer.pos == 400
    assert log2.eps[1] > 0.95  # ε restarts in chunk 2 instead of staying at its final value
    assert log2.eps[-1] == pytest.approx(0.05)


def test_foreach_adam_gives_bitwise_the_same_dqn(tmp_path) -> None:
    """The multi-tensor Adam that build_model and load_checkpoint switch on changes speed, not results."""
    task = get_task("gridworld")
    kw = {"policy_kwargs": {"net_arch": [64, 64]}, "learning_starts": 20, "buffer_size": 1000}
    models = []
    for foreach in (True, False):
        model = build_model(task, make_shaped_env(task, {}, 5, None, 0.0, 0), seed=3, dqn_kwargs=kw)
        assert all(g["foreach"] for g in model.policy.optimizer.param_groups)
        for g in model.policy.optimizer.param_groups:
            g["foreach"] = foreach
        models.append(train_chunk(model, 400, 1))
    fast, plain = (m.policy.state_dict() for m in models)
    assert any(not torch.equal(fast[k], build_model(task, make_shaped_env(task, {}, 5, None, 0.0, 0), 3, kw)
                               .policy.state_dict()[k]) for k in fast)  # it did train
    assert all(torch.equal(fast[k], plain[k]) for k in fast)
    save_checkpoint(models[1], tmp_path / "ck")  # saved with foreach off
    loaded = load_checkpoint(tmp_path / "ck", make_shaped_env(task, {}, 5, None, 0.0, 1))
    assert all(g["foreach"] for g in loaded.policy.optimizer.param_groups)


def test_a_chunk_leaves_no_logger_directory_behind(tmp_path, monkeypatch) -> None:
    """SB3 makes a directory for its default logger on every learn(); a chunk brings its own, silent one."""
    from stable_baselines3.common.monitor import Monitor

    from iters.core import training
    from iters.core.envs.registry import get_task

    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    task = get_task("gridworld")
    model = training.build_model(task, Monitor(task.make_env()), seed=0,
                                 dqn_kwargs={"learning_starts": 10, "buffer_size": 200}, relabelling=False)
    training.train_chunk(model, 50, 1)
    training.train_chunk(model, 50, 2)
    assert list(tmp_path.glob("SB3-*")) == []
