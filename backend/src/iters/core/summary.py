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

from iters.core.shaping import ShapedReward, window_l
from iters.core.spec import TaskSpec, Trajectory
from iters.core.unroll_envs import make_slots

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


class _SlotEnv:
    """Builds one unroll slot (picklable, for an env process): task env -> ShapedReward (R_s, no windows kept)."""

    def __init__(self, task: TaskSpec, kwargs: dict[str, Any], l: int, reward_model: Any, lmbda: float,  # noqa: E741
                 seed: int) -> None:
        self.task, self.kwargs, self.l = task, kwargs, int(l)
        self.reward_model, self.lmbda, self.seed = reward_model, float(lmbda), int(seed)

    def __call__(self) -> ShapedReward:
        return ShapedReward(self.task.make_env(**self.kwargs), self.task, self.l, self.reward_model, self.lmbda,
                            seed=self.seed, store_windows=False)


def unroll(task: TaskSpec, env_kwargs: dict[str, Any] | None, act: ActFn, episodes: int, seed: int,
           codec: Any = 5, reward_model: Any = None, lmbda: float = 0.0, n_envs: int = 8,
           record_frames: bool = True, max_steps: int = 100_000,
           progress: Callable[[int, int], Any] | None = None, processes: int = 1) -> list[Trajectory]:
    """Run ``episodes`` episodes (seeds seed, seed+1, ...) and return them as Trajectories;
    ``progress(done, episodes)`` after each finished episode. ``n_envs`` episodes run side by side (one
    policy call per step for all of them), stepped in ``processes`` env processes (1: this process); the
    trajectories are the same for any ``processes`` (unroll_envs.py)."""
    from iters.core.training import ENV_START_METHOD, preload_forkserver

    kwargs = {**(task.env_kwargs or {}), **(env_kwargs or {})}
    n_envs = max(1, min(n_envs, episodes))
    factories = [_SlotEnv(task, kwargs, window_l(codec), reward_model, lmbda, seed + 7 * i) for i in range(n_envs)]
    slots = make_slots(factories, processes, prepare=lambda: preload_forkserver(task, env_kwargs),
                       start_method=ENV_START_METHOD)
    out: list[Trajectory | None] = [None] * episodes
    recs: list[dict[str, Any] | None] = [None] * n_envs
    obs: list[Any] = [None] * n_envs
    next_ep = 0
    finished = 0

    def start(ids: list[int]) -> None:
        nonlocal next_ep
        eps = list(range(next_ep, next_ep + len(ids)))
        next_ep += len(ids)
        for i, ep, (o, info) in zip(ids, eps, slots.reset_many([(i, seed + ep) for i, ep in zip(ids, eps)])):
            obs[i] = o
            recs[i] = {"ep": ep, "states": [np.asarray(task.state_of(o), np.float32)], "actions": [], "env": [],
                       "true": [], "train": [], "frames": [info.get("frame", {})] if record_frames else []}

    try:
        start(list(range(n_envs)))
        active = list(range(n_envs))
        while active:
            actions = [int(a) for a in act(np.stack([np.asarray(obs[i]) for i in active]))]
            still: list[int] = []
            restart: list[int] = []
            for i, a, (o, r, term, trunc, info) in zip(active, actions, slots.step_many(list(zip(active, actions)))):
                rec = recs[i]
                assert rec is not None
                rec["states"].append(np.asarray(task.state_of(o), np.float32))
                rec["actions"].append(a)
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
                    if next_ep + len(restart) < episodes:
                        restart.append(i)
                        still.append(i)
                else:
                    still.append(i)
            if restart:
                start(restart)
            active = still
    finally:
        slots.close()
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
              progress: Callable[[int, int], Any] | None = None, processes: int = 1) -> list[Trajectory]:
    """Top-m of ``episodes`` unrolled trajectories by training return (ties: earlier episode first);
    ``processes``: env processes of the unroll."""
    trajs = unroll(task, env_kwargs, policy_act(model, deterministic), episodes, seed, codec, reward_model, lmbda,
                   progress=progress, processes=processes)
    order = sorted(range(len(trajs)), key=lambda i: (-train_return(trajs[i]), i))
    top = [trajs[i] for i in order[:m]]
    for rank, t in enumerate(top):
        t.info.update({"rank": rank, "train_return": train_return(t), "env_return": float(np.sum(t.env_rewards)),
                       "true_return": float(np.nansum(t.true_rewards))})
    return top
