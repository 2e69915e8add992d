"""Gradient steps during the env step (OverlapDQN, vec_overlap.py): with n_envs = 2 they run between
step_async and step_wait, the counts (gradient steps, transitions, target updates) at every rollout start,
mid-chunk checkpoint and chunk end are plain SB3's, the result is deterministic; one env is SB3 as is."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import DQN  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnvWrapper  # noqa: E402

from iters.core import chunk_checkpoint, loop, training  # noqa: E402
from iters.core.envs.registry import get_task  # noqa: E402
from iters.core.reward_model import RewardModel  # noqa: E402
from iters.core.vec_overlap import OverlapDQN  # noqa: E402

TINY = {"policy_kwargs": {"net_arch": [16]}, "learning_starts": 50, "buffer_size": 1000}


class EventLog(VecEnvWrapper):
    """Logs step_async / step_wait; ``log_updates`` adds one "update" per optimizer step of a model."""

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self.events: list[str] = []

    def reset(self) -> Any:
        return self.venv.reset()

    def step_async(self, actions: Any) -> None:
        self.events.append("async")
        self.venv.step_async(actions)

    def step_wait(self) -> Any:
        out = self.venv.step_wait()
        self.events.append("wait")
        return out

    def log_updates(self, model: DQN) -> None:
        opt = model.policy.optimizer
        step = opt.step

        def logged(*a: Any, **kw: Any) -> Any:
            self.events.append("update")
            return step(*a, **kw)
        opt.step = logged  # type: ignore[method-assign]

    def windows(self) -> tuple[list[int], int]:
        """Updates inside each step_async → step_wait window, and updates outside any window."""
        inside, outside, current = [], 0, None
        for e in self.events:
            if e == "async":
                current = 0
            elif e == "wait":
                inside.append(current)
                current = None
            elif current is None:
                outside += 1
            else:
                current += 1
        return inside, outside


class Counts(BaseCallback):
    """(transitions, gradient steps, target-update calls, buffer rows) at every rollout start and at the end."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, int, int, int]] = []

    def _row(self) -> tuple[int, int, int, int]:
        m = self.model
        return int(m.num_timesteps), int(m._n_updates), int(m._n_calls), int(m.replay_buffer.pos)

    def _on_rollout_start(self) -> None:
        self.rows.append(self._row())

    def _on_training_end(self) -> None:
        self.rows.append(self._row())

    def _on_step(self) -> bool:
        return True


def _weights(model: DQN) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def _logged_chunk(n_envs: int, overlap: bool, k: int = 200, dqn: dict | None = None) -> tuple[OverlapDQN, EventLog]:
    task = get_task("gridworld")
    env = training.make_train_env(task, {}, 5, None, 0.0, seed=11, n_envs=n_envs)
    venv = EventLog(env if n_envs > 1 else DummyVecEnv([lambda: env]))
    model = training.build_model(task, venv, 0, {**TINY, **(dqn or {})})
    model.overlap_env_steps = overlap
    venv.log_updates(model)
    training.train_chunk(model, k, 1)
    venv.close()
    return model, venv


def test_the_gradient_steps_run_while_the_env_processes_step() -> None:
    model, log = _logged_chunk(2, overlap=True)
    assert isinstance(log.venv, SubprocVecEnv) and isinstance(model, OverlapDQN)
    inside, outside = log.windows()
    # 100 vec-steps of 2 transitions; SB3 trains after a vec-step that ends past learning_starts (50): from
    # the 26th on, 2 gradient steps each, all of them while the env processes compute the step
    assert outside == 0 and inside == [0] * 25 + [2] * 75
    assert model._n_updates == 150 and model.num_timesteps == 200
    # plain SB3's order (the code before the overlap): every update after step_wait, none during the step
    plain, log = _logged_chunk(2, overlap=False)
    inside, outside = log.windows()
    assert inside == [0] * 100 and outside == 150 and plain._n_updates == 150


def test_one_env_is_sb3s_dqn_unchanged(monkeypatch: pytest.MonkeyPatch) -> None:
    model, log = _logged_chunk(1, overlap=True)
    inside, outside = log.windows()
    assert inside == [0] * 200 and outside == 150
    monkeypatch.setattr(training, "OverlapDQN", DQN)  # build_model with SB3's own class
    stock, _ = _logged_chunk(1, overlap=True)
    assert type(stock) is DQN and _same(_weights(model), _weights(stock))


@pytest.mark.parametrize("dqn", [{}, {"train_freq": 3, "gradient_steps": -1}, {"train_freq": 2, "gradient_steps": 3,
                                                                             "target_update_interval": 7}])
def test_counts_at_every_rollout_start_and_the_chunk_end_are_plain_sb3s(dqn: dict) -> None:
    task = get_task("gridworld")
    runs = {}
    for overlap in (True, False):
        env = training.make_train_env(task, {}, 5, None, 0.0, seed=11, n_envs=2)
        model = training.build_model(task, env, 0, {**TINY, **dqn})
        model.overlap_env_steps = overlap
        counts = Counts()
        training.train_chunk(model, 301, 1, counts)
        env.close()
        runs[overlap] = (counts.rows, _weights(model), model)
    (rows, w, m), (plain_rows, plain_w, p) = runs[True], runs[False]
    assert rows == plain_rows and len(rows) > 50
    assert m.num_timesteps == p.num_timesteps and m._n_updates == p._n_updates > 0
    assert m._n_calls == p._n_calls and m.exploration_rate == p.exploration_rate
    assert not _same(w, plain_w)  # the learning did change: its batches lack the vec-step being stepped


def test_two_runs_give_the_same_weights_in_processes_and_in_one_process() -> None:
    task = get_task("gridworld")
    rs = RewardModel(task.window_size(5), seed=0)
    out = []
    for kind in ("sub", "sub", "dummy"):
        if kind == "sub":
            env = training.make_train_env(task, {}, 5, rs, 0.5, seed=11, n_envs=2)
        else:
            env = DummyVecEnv([training._SubEnvFactory(task, {}, 5, rs, 0.5, 11, i) for i in range(2)])
        model = training.build_model(task, env, 3, TINY)
        training.train_chunk(model, 250, 1)
        env.close()
        out.append((_weights(model), model.replay_buffer.rewards.copy()))
    assert all(_same(out[0][0], w) and (out[0][1] == r).all() for w, r in out[1:])


def test_a_callback_that_stops_learn_leaves_nothing_owed() -> None:
    class StopAt(BaseCallback):
        def _on_step(self) -> bool:
            return self.model.num_timesteps < 120

    task = get_task("gridworld")
    env = training.make_train_env(task, {}, 5, None, 0.0, seed=11, n_envs=2)
    model = training.build_model(task, env, 0, TINY)
    training.train_chunk(model, 300, 1, StopAt())
    # stopped at the vec-step reaching 120: its 2 gradient steps ran during its env step (SB3 skips them)
    assert model.num_timesteps == 120 and model._n_updates == 2 * len(range(52, 121, 2))  # plain: to 118
    assert model._prepaid_steps == 0 and not model._target_updated
    training.train_chunk(model, 100, 2)  # a later learn starts clean
    env.close()
    assert model.num_timesteps == 220 and model._n_updates == 2 * len(range(52, 221, 2))


def _loop_cfg(wd: Path, every: int = 150) -> loop.RunConfig:
    return loop.RunConfig(env="gridworld", workdir=str(wd), k=500, n=2, p=100, eval_episodes=2, summary_episodes=2,
                          b0_episodes=2, dqn={"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50,
                                              "buffer_size": 2000}, n_envs=2, checkpoint_every=every)


def test_mid_chunk_checkpoints_and_the_chunk_checkpoint_have_plain_sb3s_gradient_steps(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    orig = chunk_checkpoint.save_partial
    saves: dict[bool, list[tuple[int, int, int, int]]] = {True: [], False: []}
    ends: dict[bool, tuple[int, int]] = {}
    for overlap in (True, False):
        monkeypatch.setattr(OverlapDQN, "overlap_env_steps", overlap)

        def spy(model, path, chunk_start, meta=None, overlap=overlap):
            out = orig(model, path, chunk_start, meta)
            saved = OverlapDQN.load(Path(path) / "model.zip", device="cpu")  # what a resume starts from
            saves[overlap].append((int(model.num_timesteps), int(model._n_updates), int(saved._n_updates),
                                   int(saved._n_calls)))
            return out
        monkeypatch.setattr(chunk_checkpoint, "save_partial", spy)
        wd = tmp_path / f"run-{overlap}"
        loop.init_run(_loop_cfg(wd))
        meta = loop.train_chunk(_loop_cfg(wd), 1)
        ck = OverlapDQN.load(wd / "ckpt/iter_1/model.zip", device="cpu")
        ends[overlap] = (int(meta["num_timesteps"]), int(ck._n_updates))
        assert json.loads((wd / "ckpt/iter_1/meta.json").read_text())["n_envs"] == 2
    assert [s[0] for s in saves[True]] == [150, 300, 450] and saves[True] == saves[False]
    assert all(live == saved for _, live, saved, _ in saves[True])
    assert ends[True] == ends[False] == (500, 450)
