"""Mid-chunk checkpoints: a chunk stopped part-way (a killed worker) resumes from its last one, and trains
on exactly as it would have without the stop.

``MidChunkCheckpoint`` (an SB3 callback) writes ``ckpt/partial_<i>/`` atomically whenever the next rollout
would leave more than ``every`` transitions of the chunk unsaved. It saves at the start of a rollout, where
the previous rollout's transitions are stored and its gradient steps done, so model, replay buffer and envs
agree. What it saves:

- ``model.zip``: SB3's save (weights, optimizer, target network, counters, ``_last_obs``, ε);
- ``replay_buffer.pkl``: the replay buffer (shaped rewards already relabelled for this chunk's R_s);
- ``state.pkl``: what SB3's save leaves out and the next transitions depend on: the generator states of
  python, numpy (ε-greedy coin, replay sampling), torch and the action space (random actions; SB3 reseeds
  all of them on load), and each env's state mid-episode: the instance dict of its outermost wrapper, which
  holds the wrapper stack (shaping windows and their padding generator, Monitor) and the env with its own
  generator. ``get_attr``/``set_attr`` fetch and restore it in the env processes of a SubprocVecEnv too;
- ``meta.json``, written last: the chunk's first step, the transitions done, the relabelled count, n envs.

``resume`` loads them onto a fresh env of the chunk; ``training.train_chunk(..., done=...)`` then trains the
remaining transitions with the chunk's ε schedule, so the chunk ends bitwise as without the stop
(tests/core/test_chunk_checkpoint.py). Saving copies the replay buffer each time
(bench/chunk_checkpoint.py measures it). A finished chunk removes its ``partial_<i>``; a chunk that starts
removes those of every other chunk (:func:`discard_stale`), the one it may resume from stays.
"""
from __future__ import annotations

import json
import logging
import os
import pickle
import random
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from iters.core.atomic import atomic_dir
from iters.core.reward_model import configure_torch_threads
from iters.core.vec_overlap import OverlapDQN

__all__ = ["DEFAULT_EVERY", "MidChunkCheckpoint", "Resumed", "partial_path", "save_partial", "resume",
           "partial_n_envs", "discard", "discard_stale"]

log = logging.getLogger("iters.core")

#: transitions a stopped chunk redoes at most
DEFAULT_EVERY = 2000
_STATE_VERSION = 1


def partial_path(workdir: str | os.PathLike, i: int) -> Path:
    """Where chunk i keeps its mid-chunk checkpoint (beside ``ckpt/iter_<i>``, which means "chunk done")."""
    return Path(workdir) / "ckpt" / f"partial_{int(i)}"


def _rng_state(model: DQN) -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "action_space": model.action_space.np_random.bit_generator.state}


def _set_rng_state(model: DQN, state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    model.action_space.np_random.bit_generator.state = state["action_space"]


def _env_states(env: VecEnv) -> list[bytes]:
    return [pickle.dumps(d, protocol=pickle.HIGHEST_PROTOCOL) for d in env.get_attr("__dict__")]


def save_partial(model: DQN, path: str | os.PathLike, chunk_start: int, meta: dict[str, Any] | None = None) -> Path:
    """Write the mid-chunk checkpoint of ``model`` (its chunk began at step ``chunk_start``) atomically."""
    path = Path(path)
    with atomic_dir(path) as tmp:
        model.save(tmp / "model.zip")
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
        assert model.env is not None
        state = {"version": _STATE_VERSION, "rng": _rng_state(model), "envs": _env_states(model.env)}
        (tmp / "state.pkl").write_bytes(pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL))
        info = {**(meta or {}), "chunk_start": int(chunk_start), "done": int(model.num_timesteps) - int(chunk_start),
                "num_timesteps": int(model.num_timesteps), "n_envs": int(model.n_envs)}
        (tmp / "meta.json").write_text(json.dumps(info, indent=1))
    return path


def _meta(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads((path / "meta.json").read_text())
    except (OSError, ValueError):
        return None


def partial_n_envs(path: str | os.PathLike) -> int | None:
    """The number of envs of a mid-chunk checkpoint (None: there is none)."""
    meta = _meta(Path(path))
    return None if meta is None else int(meta["n_envs"])


@dataclass
class Resumed:
    model: DQN
    done: int  # transitions of the chunk trained before the stop
    meta: dict[str, Any]


def resume(path: str | os.PathLike, env: Any, threads: int = 1) -> Resumed | None:
    """The model of a mid-chunk checkpoint on ``env`` (a fresh env of the same chunk, same n), with its
    replay buffer, generators and env states back; None if there is no complete one."""
    from iters.core.training import use_foreach_optimizer

    path = Path(path)
    meta = _meta(path)
    if meta is None:
        return None
    configure_torch_threads(threads)
    n = env.num_envs if isinstance(env, VecEnv) else 1
    if int(meta["n_envs"]) != n:
        raise ValueError(f"{path} was trained with {meta['n_envs']} env(s), not {n}")
    state = pickle.loads((path / "state.pkl").read_bytes())
    if state.get("version") != _STATE_VERSION:
        raise ValueError(f"{path}: state version {state.get('version')} is not {_STATE_VERSION}")
    # force_reset=False keeps _last_obs: the episodes go on where they were (their envs restored below)
    model = OverlapDQN.load(path / "model.zip", env=env, device="cpu", force_reset=False)
    model.load_replay_buffer(path / "replay_buffer.pkl")
    assert model.env is not None
    for idx, blob in enumerate(state["envs"]):
        model.env.set_attr("__dict__", pickle.loads(blob), indices=[idx])
    _set_rng_state(model, state["rng"])  # after the load, which reseeds them
    return Resumed(use_foreach_optimizer(model), int(meta["done"]), meta)


def discard(path: str | os.PathLike) -> None:
    """Remove a mid-chunk checkpoint (its chunk is done, or it cannot be used)."""
    shutil.rmtree(path, ignore_errors=True)


# ``partial_<j>`` and the temporaries of its saves (``.partial_<j>-…``, see atomic_dir)
_PARTIAL = re.compile(r"^\.?partial_(\d+)(?:-.*)?$")


def discard_stale(workdir: str | os.PathLike, i: int) -> list[Path]:
    """Remove the mid-chunk checkpoints (and temporaries of killed saves) of every chunk but ``i``, the chunk
    starting now: a chunk j < i is done (a stop between its final save and :func:`discard` left it), and a
    chunk j > i would follow a history the run no longer has (it went back to an earlier iteration). Only
    ``partial_<i>`` can be resumed from. Returns what was removed."""
    ckpt = Path(workdir) / "ckpt"
    stale = sorted(p for p in (ckpt.iterdir() if ckpt.is_dir() else ())
                   if (m := _PARTIAL.match(p.name)) is not None and int(m.group(1)) != int(i))
    for path in stale:
        log.info("removing stale mid-chunk checkpoint %s (chunk %s starts)", path, i)
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    return stale


def _rollout_transitions(model: DQN) -> int:
    tf = model.train_freq
    unit = getattr(tf.unit, "value", tf.unit)
    return int(tf.frequency) * int(model.n_envs) if unit == "step" else int(model.n_envs)


class MidChunkCheckpoint(BaseCallback):
    """Saves ``save_partial`` so that at most ``every`` transitions of the chunk are ever unsaved (a rollout
    of train_freq vec-steps is the unit: with 1 env and train_freq 1, at every multiple of ``every``).
    ``done`` is the transitions already trained (a resumed chunk); ``meta`` is stored with each save."""

    def __init__(self, path: str | os.PathLike, every: int, chunk_start: int, done: int = 0,
                 meta: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.path, self.every = Path(path), int(every)
        self.chunk_start, self.saved_at = int(chunk_start), int(done)
        self.meta = dict(meta or {})
        self.saves = 0

    def _on_rollout_start(self) -> None:
        if self.every <= 0:
            return
        done = int(self.model.num_timesteps) - self.chunk_start
        if done - self.saved_at + _rollout_transitions(self.model) > self.every:
            save_partial(self.model, self.path, self.chunk_start, self.meta)
            self.saved_at, self.saves = done, self.saves + 1

    def _on_step(self) -> bool:
        return True
