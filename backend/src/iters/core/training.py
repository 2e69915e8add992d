"""Chunked SB3 DQN: build, train k more steps per iteration, checkpoint model + replay buffer.

SB3 recomputes exploration progress per ``learn`` call against ``num_timesteps_at_start + k``, so ε
would only decay inside the first chunk. ``ChunkEpsilon`` is installed before every chunk (also after a
load) and decays ε from ``exploration_initial_eps`` to ``exploration_final_eps`` over the first
``fraction·k`` steps *of the chunk*, with fraction = max(0.05, 0.8 − 0.01·iteration) (reference code).
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor

from iters.core.envs.generic import dqn_defaults
from iters.core.reward_model import configure_torch_threads
from iters.core.shaping import ShapedReward, ShapingReplayBuffer
from iters.core.spec import TaskSpec

__all__ = ["DEFAULT_DQN", "dqn_kwargs_for", "ChunkEpsilon", "ProgressCallback", "exploration_fraction",
           "build_model", "use_foreach_optimizer", "train_chunk", "save_checkpoint", "chunk_done",
           "checkpoint_complete", "load_checkpoint", "make_shaped_env"]

# The reference configuration (shared with the task specs) plus the ε bounds the chunk schedule uses.
DEFAULT_DQN: dict[str, Any] = {
    **dqn_defaults(0.98),
    "gradient_steps": 1,
    "exploration_initial_eps": 1.0,
    "exploration_final_eps": 0.05,
}

ProgressFn = Callable[[int, int], Any]


def dqn_kwargs_for(task: TaskSpec, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """DEFAULT_DQN <- task.defaults['dqn'] (and 'gamma') <- overrides."""
    kw = dict(DEFAULT_DQN)
    d = task.defaults or {}
    task_dqn = d.get("dqn") or d.get("dqn_kwargs") or {}
    if "gamma" in d:
        kw["gamma"] = d["gamma"]
    kw.update(task_dqn)
    kw.update(overrides or {})
    return kw


def exploration_fraction(iteration: int) -> float:
    return max(0.05, 0.8 - 0.01 * iteration)


class ChunkEpsilon:
    """ε schedule over one chunk, expressed through SB3's progress_remaining of this learn call."""

    def __init__(self, start_step: int, k: int, fraction: float, eps_init: float, eps_final: float) -> None:
        self.start_step, self.k, self.fraction = int(start_step), int(k), float(fraction)
        self.eps_init, self.eps_final = float(eps_init), float(eps_final)

    def at_chunk_step(self, step: int) -> float:
        prog = step / max(1, self.k)
        if prog >= self.fraction:
            return self.eps_final
        return self.eps_init + prog * (self.eps_final - self.eps_init) / self.fraction

    def __call__(self, progress_remaining: float) -> float:
        total = self.start_step + self.k  # SB3: _total_timesteps for learn(k, reset_num_timesteps=False)
        step = (1.0 - progress_remaining) * total - self.start_step
        return self.at_chunk_step(max(0.0, step))


class ProgressCallback(BaseCallback):
    """Calls ``fn(done, total)`` every ``every`` steps and at the end; ``fn`` returning False stops."""

    def __init__(self, fn: ProgressFn, total: int, every: int = 500) -> None:
        super().__init__()
        self.fn, self.total, self.every = fn, int(total), max(1, int(every))

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            return self.fn(min(self.n_calls, self.total), self.total) is not False
        return True

    def _on_training_end(self) -> None:
        self.fn(min(self.n_calls, self.total), self.total)


def make_shaped_env(task: TaskSpec, env_kwargs: dict[str, Any] | None, codec: Any, reward_model: Any,
                    lmbda: float, seed: int) -> ShapedReward:
    """task env -> Monitor (episode stats on R_env) -> ShapedReward."""
    env = task.make_env(**{**(task.env_kwargs or {}), **(env_kwargs or {})})
    env = Monitor(env)
    return ShapedReward(env, task, codec, reward_model, lmbda, seed=seed)


def _buffer_kwargs(env: gym.Env, task: TaskSpec) -> dict[str, Any]:
    sw = env
    while not isinstance(sw, ShapedReward) and hasattr(sw, "env"):
        sw = sw.env
    if isinstance(sw, ShapedReward):
        return {"window_count": sw.l, "window_size": sw.enc.size}
    return {"window_count": 1, "window_size": 1}


def use_foreach_optimizer(model: DQN) -> DQN:
    """Switch the policy's optimizer to torch's multi-tensor (foreach) update.

    torch takes that path by default only for GPU tensors; on the CPU Adam then updates parameter by
    parameter. The foreach update is bitwise the same (tests/core/test_training.py) and took 5–7 % less
    time per chunk (bench/adam_foreach.py). Set on the optimizer, not in the DQN kwargs, so cache keys and
    old checkpoints are unaffected (a loaded optimizer state brings back its saved ``foreach``).
    """
    for group in model.policy.optimizer.param_groups:
        if "foreach" in group:
            group["foreach"] = True
    return model


def build_model(task: TaskSpec, env: gym.Env, seed: int, dqn_kwargs: dict[str, Any] | None = None,
                threads: int = 1, relabelling: bool = True) -> DQN:
    """A fresh DQN with the ShapingReplayBuffer (so stored rewards can be relabelled); ``relabelling=False``
    keeps SB3's plain ReplayBuffer (the unshaped arm of the overhead benches)."""
    configure_torch_threads(threads)
    kw = dqn_kwargs_for(task, dqn_kwargs)
    kw.setdefault("exploration_fraction", exploration_fraction(1))
    if relabelling:
        kw.update(replay_buffer_class=ShapingReplayBuffer, replay_buffer_kwargs=_buffer_kwargs(env, task))
    return use_foreach_optimizer(DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kw))


def train_chunk(model: DQN, k: int, iteration: int, callback: BaseCallback | None = None) -> DQN:
    """Train ``k`` more steps with this chunk's ε schedule (installed here, after any load)."""
    frac = exploration_fraction(iteration)
    model.exploration_fraction = frac
    model.exploration_schedule = ChunkEpsilon(model.num_timesteps, k, frac, model.exploration_initial_eps,
                                              model.exploration_final_eps)
    model.learn(int(k), reset_num_timesteps=False, callback=callback, progress_bar=False)
    return model


def save_checkpoint(model: DQN, path: str | Path, meta: dict[str, Any] | None = None) -> Path:
    """Write ``path/`` = model.zip + replay_buffer.pkl + meta.json atomically (tmp dir + os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}-"))
    try:
        model.save(tmp / "model.zip")
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
        info = {"num_timesteps": int(model.num_timesteps), "buffer_pos": int(model.replay_buffer.pos),
                "buffer_full": bool(model.replay_buffer.full), **(meta or {})}
        (tmp / "meta.json").write_text(json.dumps(info, indent=1))
        if path.exists():  # idempotent re-save of the same iteration
            old = path.with_name(f".{path.name}-old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return path


def chunk_done(path: str | Path) -> bool:
    """The chunk finished: its meta.json is written last, atomically with the model (the model itself may
    have been left out of a run archive, see run_archive.py, since its results are cached)."""
    return (Path(path) / "meta.json").exists()


def checkpoint_complete(path: str | Path) -> bool:
    """The chunk finished and was saved (its replay buffer may since have been pruned, see loop.py)."""
    p = Path(path)
    return (p / "meta.json").exists() and (p / "model.zip").exists()


def load_checkpoint(path: str | Path, env: gym.Env, threads: int = 1) -> DQN:
    """DQN + its replay buffer back from ``save_checkpoint`` (new env attached, episode restarts)."""
    configure_torch_threads(threads)
    path = Path(path)
    if not (path / "replay_buffer.pkl").exists():
        raise FileNotFoundError(f"{path} has no replay buffer (pruned?): cannot resume training from it")
    model = DQN.load(path / "model.zip", env=env, device="cpu")
    model.load_replay_buffer(path / "replay_buffer.pkl")
    return use_foreach_optimizer(model)
