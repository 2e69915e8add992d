"""Baselines for evaluation only: M_env (trained on R_env) and M_true (trained on R_true).

Each is trained like ITERS (n chunks of k steps, the same per-chunk ε schedule) so that the curves
line up iteration by iteration, and evaluated after every chunk. Results are cached under
``artifacts/baselines/<kind>-<env>-s<seed>-<hash>/`` keyed by (env name, env kwargs, seed, k, DQN kwargs,
eval episodes); asking for more chunks than cached trains on from the last chunk checkpoint. One process
at a time trains a cache directory (``.lock``); another one asking for it waits and then reads its curve.
"""
from __future__ import annotations

import hashlib
import json
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Literal, SupportsFloat

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor

from iters.core.atomic import atomic_write, dir_lock
from iters.core.evaluation import evaluate_policy
from iters.core.spec import TaskSpec
from iters.core.training import (ProgressCallback, build_model, checkpoint_complete, dqn_kwargs_for,
                                 load_checkpoint, save_checkpoint, train_chunk)

__all__ = ["TrueReward", "baseline_key", "baseline_dir", "baseline_model_path", "train_baseline", "BaselineKind"]

BaselineKind = Literal["env", "true"]


class TrueReward(gym.Wrapper):
    """Replace the reward by ``info['r_true']`` (keeps R_env in ``info['r_env']``)."""

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, r, term, trunc, info = self.env.step(action)
        info["r_env"] = float(r)
        return obs, float(info["r_true"]), term, trunc, info


def baseline_key(task: TaskSpec, env_kwargs: dict[str, Any], seed: int, k: int, n: int,
                 dqn_kwargs: dict[str, Any], eval_episodes: int) -> str:
    """Cache key. ``n`` is left out on purpose: chunk i trains the same whatever n is (the ε schedule is
    per chunk), so a baseline of n chunks is a prefix of one with more and the cache just grows."""
    blob = json.dumps({"env": task.name, "env_kwargs": env_kwargs, "seed": seed, "k": k,
                       "dqn": dqn_kwargs_for(task, dqn_kwargs), "eval": eval_episodes}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def baseline_dir(artifacts: str | Path, kind: BaselineKind, task: TaskSpec, env_kwargs: dict[str, Any], seed: int,
                 k: int, n: int, dqn_kwargs: dict[str, Any] | None, eval_episodes: int) -> Path:
    key = baseline_key(task, env_kwargs, seed, k, n, dqn_kwargs or {}, eval_episodes)
    return Path(artifacts) / "baselines" / f"{kind}-{task.name}-s{seed}-{key}"


def _write_json(path: Path, obj: Any) -> None:
    atomic_write(path, json.dumps(obj, indent=1, default=float))


@contextmanager
def training_lock(d: Path, wait: bool = True) -> Iterator[None]:
    """Exclusive lock on ``d`` while a baseline trains (``atomic.dir_lock``). ``wait``: block until the holder
    is done (the ITERS job that needs M_env for B⁽⁰⁾ and M_env's own job of one ``iters reproduce --jobs 2``
    ask for the same directory); else raise RuntimeError."""
    with dir_lock(d, "baseline directory", wait=wait):
        yield


def train_baseline(task: TaskSpec, kind: BaselineKind, env_kwargs: dict[str, Any] | None, seed: int, k: int, n: int,
                   artifacts: str | Path, dqn_kwargs: dict[str, Any] | None = None, eval_episodes: int = 100,
                   progress: Callable[[int, int], Any] | None = None) -> list[dict[str, Any]]:
    """Per-iteration evaluations of the baseline (cached); trains what is missing."""
    if kind == "true" and not task.has_true_reward:
        raise ValueError(f"task {task.name!r} has no R_true, so M_true cannot be trained")
    env_kwargs = {**(task.env_kwargs or {}), **(task.defaults.get("env_kwargs") or {}), **(env_kwargs or {})}
    d = baseline_dir(artifacts, kind, task, env_kwargs, seed, k, n, dqn_kwargs, eval_episodes)
    with training_lock(d):
        return _train_locked(task, kind, env_kwargs, seed, k, n, d, dqn_kwargs, eval_episodes, progress)


def _train_locked(task: TaskSpec, kind: BaselineKind, env_kwargs: dict[str, Any], seed: int, k: int, n: int, d: Path,
                  dqn_kwargs: dict[str, Any] | None, eval_episodes: int,
                  progress: Callable[[int, int], Any] | None) -> list[dict[str, Any]]:
    curve_path = d / "curve.json"
    curve: list[dict[str, Any]] = json.loads(curve_path.read_text()) if curve_path.exists() else []
    if len(curve) >= n:
        return curve[:n]

    def make() -> gym.Env:
        env = Monitor(task.make_env(**env_kwargs))
        return TrueReward(env) if kind == "true" else env

    ck = d / "checkpoint"
    done = len(curve)
    ck_it = json.loads((ck / "meta.json").read_text()).get("iteration", 0) if checkpoint_complete(ck) else 0
    if ck_it and ck_it in (done, done + 1):
        model = load_checkpoint(ck, make())
        if ck_it == done + 1:  # crashed between checkpoint and curve write: evaluate that chunk
            ev = evaluate_policy(task, env_kwargs, model, eval_episodes, seed)
            curve.append({"iteration": ck_it, "steps": int(model.num_timesteps), **ev})
            _write_json(curve_path, curve)
            done = ck_it
    else:
        curve, done = [], 0
        model = build_model(task, make(), seed, dqn_kwargs)
    for i in range(done + 1, n + 1):
        cb = ProgressCallback(lambda s, t, i=i: progress((i - 1) * k + s, n * k), k) if progress else None
        train_chunk(model, k, i, cb)
        ev = evaluate_policy(task, env_kwargs, model, eval_episodes, seed)
        curve.append({"iteration": i, "steps": int(model.num_timesteps), **ev})
        model.save(d / f"model_{i}.zip")
        save_checkpoint(model, ck, {"iteration": i})
        _write_json(curve_path, curve)
    return curve


def baseline_model_path(artifacts: str | Path, kind: BaselineKind, task: TaskSpec, env_kwargs: dict[str, Any],
                        seed: int, k: int, iteration: int, dqn_kwargs: dict[str, Any] | None,
                        eval_episodes: int) -> Path:
    """The policy of the baseline after ``iteration`` chunks (saved by :func:`train_baseline`)."""
    env_kwargs = {**(task.env_kwargs or {}), **(task.defaults.get("env_kwargs") or {}), **(env_kwargs or {})}
    return baseline_dir(artifacts, kind, task, env_kwargs, seed, k, iteration, dqn_kwargs, eval_episodes) / \
        f"model_{iteration}.zip"
