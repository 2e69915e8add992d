"""MountainCar as an ITERS Studio plug-in: named features with their bounds, the actions, a metric and a
scripted user for the unwanted behaviour, "rocking back and forth" (pushing left and right in turn at
every step, which wastes the engine without building up a swing).

ITERS Studio loads :func:`task` through the ``iters.tasks`` entry point of this package; nothing here
imports torch (the API process builds the spec too).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from iters.core.envs.generic import task_from_gym
from iters.core.explanations import ActionExplanation
from iters.core.spec import FeatureSpec, MarkSpec, TaskSpec, Trajectory

PUSH_LEFT, NO_PUSH, PUSH_RIGHT = 0, 1, 2
ROCK_WINDOW = 4  # steps of a marked window: left, right, left, right (or the other way round)


def direction_flips(actions: np.ndarray) -> np.ndarray:
    """Per step t ≥ 1: True where the push reverses (left after right or right after left)."""
    a = np.asarray(actions)
    return ((a[1:] == PUSH_LEFT) & (a[:-1] == PUSH_RIGHT)) | ((a[1:] == PUSH_RIGHT) & (a[:-1] == PUSH_LEFT))


def metrics(traj: Trajectory) -> dict[str, float]:
    """Return, length, and the share of steps that reverse the push (``rocking``)."""
    flips = direction_flips(traj.actions)
    return {"return": float(np.sum(traj.env_rewards)), "length": float(traj.length),
            "goal": float(traj.length > 0 and traj.states[-1, 0] >= 0.5),
            "rocking": float(flips.mean()) if flips.size else 0.0}


def rocking_user(trajectories: Sequence[Trajectory], l: int) -> list[MarkSpec]:
    """Mark the first ``ROCK_WINDOW`` steps that push left and right in turn, in each trajectory that has them
    (explained by the actions)."""
    if l < ROCK_WINDOW:
        raise ValueError(f"the MountainCar user marks {ROCK_WINDOW}-step windows, but l={l} < {ROCK_WINDOW}")
    marks = []
    for i, traj in enumerate(trajectories):
        flips = direction_flips(traj.actions).astype(int)
        run = np.convolve(flips, np.ones(ROCK_WINDOW - 1, int), mode="valid")  # flips in each window
        hits = np.flatnonzero(run == ROCK_WINDOW - 1)
        if hits.size:
            start = int(hits[0])
            marks.append(MarkSpec(i, start, start + ROCK_WINDOW - 1, ActionExplanation()))
    return marks


def task() -> TaskSpec:
    """The plug-in's TaskSpec (gymnasium ``MountainCar-v0``)."""
    return task_from_gym(
        "mountaincar", "MountainCar-v0",
        title="MountainCar (plug-in)",
        description="gymnasium MountainCar-v0 from the iters-mountaincar plug-in package: drive the car up the "
                    "right hill; the behaviour to mark is rocking back and forth (left, right, left, right).",
        features=(FeatureSpec("position", -1.2, 0.6, "continuous", "car position (the goal is at 0.5)"),
                  FeatureSpec("velocity", -0.07, 0.07, "continuous", "car velocity")),
        action_names=("push_left", "no_push", "push_right"),
        metrics=metrics,
        primary_metric="return",
        simulated_user=rocking_user,
        simulated_user_description="marks 4 steps that push left and right in turn (action explanation)",
        defaults={"k": 10000, "n": 10, "m": 5, "l": ROCK_WINDOW, "p": 500, "lmbda": 0.5, "lambdas": [0.5],
                  "b0_episodes": 20},
    )
