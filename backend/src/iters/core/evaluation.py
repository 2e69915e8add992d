"""Evaluation of a policy: mean R_env return, mean R_true return and mean task metrics (greedy policy)."""
from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from iters.core.spec import TaskSpec, Trajectory
from iters.core.summary import policy_act, unroll

__all__ = ["EVAL_SEED_OFFSET", "evaluate_trajectories", "evaluate_policy"]

EVAL_SEED_OFFSET = 1_000_000  # evaluation episodes never share seeds with summaries


def evaluate_trajectories(task: TaskSpec, trajs: Sequence[Trajectory]) -> dict[str, float]:
    """Means over episodes: env_return, true_return, episode length and each task metric."""
    if not trajs:
        return {"episodes": 0}
    res: dict[str, float] = {
        "episodes": float(len(trajs)),
        "env_return": float(np.mean([np.sum(t.env_rewards) for t in trajs])),
        "true_return": float(np.mean([np.nansum(t.true_rewards) for t in trajs])) if task.has_true_reward
        else float("nan"),
        "env_return_std": float(np.std([np.sum(t.env_rewards) for t in trajs])),
        "length": float(np.mean([t.length for t in trajs])),
    }
    per = [task.metrics(t) for t in trajs]
    for key in per[0]:
        res[key] = float(np.mean([p[key] for p in per]))
    return res


def evaluate_policy(task: TaskSpec, env_kwargs: dict[str, Any] | None, model: Any, episodes: int,
                    seed: int, deterministic: bool = True,
                    progress: Callable[[int, int], Any] | None = None, processes: int = 1) -> dict[str, float]:
    """Unroll ``episodes`` episodes (fixed seeds from ``seed``) of the model in ``processes`` env processes
    and average them (``progress(done, episodes)`` after each)."""
    trajs = unroll(task, env_kwargs, policy_act(model, deterministic), episodes, EVAL_SEED_OFFSET + seed,
                   record_frames=True, progress=progress, processes=processes)
    return evaluate_trajectories(task, trajs)
