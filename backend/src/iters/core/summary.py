"""Unrolling a policy into Trajectory records, and the top-m summary of paper §3.1.

Several environments are stepped side by side so the policy is queried once per step for a batch
of observations. The summary ranks by the *training* return (R_env + λ·Σ R_s under the current R_s):
"the behaviour considered successful under the agent's current reward function". It unrolls the
greedy policy (``deterministic=True``) by default, the behaviour that evaluation measures too, so the
user judges what the agent would do rather than exploration noise; episodes differ by their seeds.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from iters.core.shaping import ShapedReward
from iters.core.spec import TaskSpec, Trajectory

__all__ = ["ActFn", "policy_act", "random_act", "unroll", "summarize", "train_return"]

ActFn = Callable[[np.ndarray], np.ndarray]


def policy_act(model: Any, deterministic: bool = True) -> ActFn:
    """Batched actions of an SB3 model."""
    def act(obs: np.ndarray) -> np.ndarray:
        a, _ = model.predict(obs, deterministic=deterministic)
        return np.asarray(a).reshape(-1)
    return act


def random_act(n_actions: int, seed: int = 0) -> ActFn:
    rng = np.random.default_rng(seed)
    return lambda obs: rng.integers(0, n_actions, size=obs.shape[0])


def unroll(task: TaskSpec, env_kwargs: dict[str, Any] | None, act: ActFn, episodes: int, seed: int,
           codec: Any = 5, reward_model: Any = None, lmbda: float = 0.0, n_envs: int = 8,
           record_frames: bool = True, max_steps: int = 100_000,
           progress: Callable[[int, int], Any] | None = None) -> list[Trajectory]:
    """Run ``episodes`` episodes (seeds seed, seed+1, ...) and return them as Trajectories;
    ``progress(done, episodes)`` after each finished episode."""
    kwargs = {**(task.env_kwargs or {}), **(env_kwargs or {})}
    n_envs = max(1, min(n_envs, episodes))
    envs = [ShapedReward(task.make_env(**kwargs), task, codec, reward_model, lmbda, seed=seed + 7 * i,
                         store_windows=False) for i in range(n_envs)]
    out: list[Trajectory | None] = [None] * episodes
    recs: list[dict[str, Any] | None] = [None] * n_envs
    obs: list[Any] = [None] * n_envs
    next_ep = 0
    finished = 0

    def start(i: int) -> None:
        nonlocal next_ep
        ep = next_ep
        next_ep += 1
        o, info = envs[i].reset(seed=seed + ep)
        obs[i] = o
        recs[i] = {"ep": ep, "states": [np.asarray(task.state_of(o), np.float32)], "actions": [], "env": [],
                   "true": [], "train": [], "frames": [info.get("frame", {})] if record_frames else []}

    for i in range(n_envs):
        start(i)
    active = list(range(n_envs))
    while active:
        batch = np.stack([np.asarray(obs[i]) for i in active])
        actions = act(batch)
        still: list[int] = []
        for i, a in zip(active, actions):
            o, r, term, trunc, info = envs[i].step(int(a))
            rec = recs[i]
            assert rec is not None
            rec["states"].append(np.asarray(task.state_of(o), np.float32))
            rec["actions"].append(int(a))
            rec["env"].append(info.get("r_env", r))
            rec["true"].append(info.get("r_true", np.nan))
            rec["train"].append(float(r))
            if record_frames:
                rec["frames"].append(info.get("frame", {}))
            obs[i] = o
            if term or trunc or len(rec["actions"]) >= max_steps:
                out[rec["ep"]] = _to_traj(rec, seed)
                finished += 1
                if progress is not None:
                    progress(finished, episodes)
                if next_ep < episodes:
                    start(i)
                    still.append(i)
            else:
                still.append(i)
        active = still
    for e in envs:
        e.close()
    return [t for t in out if t is not None]


def _to_traj(rec: dict[str, Any], seed: int) -> Trajectory:
    return Trajectory(
        states=np.stack(rec["states"]).astype(np.float32),
        actions=np.asarray(rec["actions"], dtype=np.int64),
        env_rewards=np.asarray(rec["env"], dtype=np.float64),
        true_rewards=np.asarray(rec["true"], dtype=np.float64),
        train_rewards=np.asarray(rec["train"], dtype=np.float64),
        frames=rec["frames"],
        info={"episode_seed": int(seed + rec["ep"])},
    )


def train_return(t: Trajectory) -> float:
    return float(np.sum(t.train_rewards))


def summarize(task: TaskSpec, env_kwargs: dict[str, Any] | None, model: Any, m: int, episodes: int, seed: int,
              codec: Any, reward_model: Any, lmbda: float, deterministic: bool = True,
              progress: Callable[[int, int], Any] | None = None) -> list[Trajectory]:
    """Top-m of ``episodes`` unrolled trajectories by training return (ties: earlier episode first)."""
    trajs = unroll(task, env_kwargs, policy_act(model, deterministic), episodes, seed, codec, reward_model, lmbda,
                   progress=progress)
    order = sorted(range(len(trajs)), key=lambda i: (-train_return(trajs[i]), i))
    top = [trajs[i] for i in order[:m]]
    for rank, t in enumerate(top):
        t.info.update({"rank": rank, "train_return": train_return(t), "env_return": float(np.sum(t.env_rewards)),
                       "true_return": float(np.nansum(t.true_rewards))})
    return top
