"""GridWorld (paper §4.1): a 5×5 grid, move forward or turn 90° clockwise, reach the goal.

R_env: +1 on the step that reaches the goal, −1 per forward step, 0 per turn (misspecified).
R_true: the same, but turns cost −1 too.
Episodes end on reaching the goal, or are truncated after 51 steps: the reference code checks
``steps > 50`` after counting the step, and its figures give the always-turning M_env a true
reward of −51 per episode, which this reproduces.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from iters.core.envs.generic import dqn_defaults, flat_state
from iters.core.spec import FeatureSpec, TaskSpec, Trajectory

SIZE = 5
MAX_STEPS = 50  # truncate once steps > MAX_STEPS, i.e. after 51 steps
FORWARD, TURN = 0, 1
#: orientation → (dx, dy); y grows downwards (row index), turning clockwise: N → E → S → W.
DIRECTIONS = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]], dtype=np.int64)
ORIENT_NAMES = ("north", "east", "south", "west")
MIN_START_DISTANCE = 2  # on both axes


class GridWorldEnv(gym.Env):
    """obs = (agent_x, agent_y, goal_x, goal_y, orient) as float32; actions 0=forward, 1=turn clockwise."""

    metadata = {"render_modes": []}

    def __init__(self, size: int = SIZE, max_steps: int = MAX_STEPS):
        if size < MIN_START_DISTANCE + 1:
            raise ValueError(f"size must be >= {MIN_START_DISTANCE + 1} so that a start ≥2 cells from the goal exists")
        self.size, self.max_steps = int(size), int(max_steps)
        hi = np.array([size - 1, size - 1, size - 1, size - 1, 3], dtype=np.float32)
        self.observation_space = gym.spaces.Box(np.zeros(5, np.float32), hi, dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self._agent = np.zeros(2, np.int64)
        self._goal = np.zeros(2, np.int64)
        self._orient = 0
        self._steps = 0

    def _obs(self) -> np.ndarray:
        return np.array([*self._agent, *self._goal, self._orient], dtype=np.float32)

    def _frame(self, action: int | None = None) -> dict[str, Any]:
        return {
            "size": self.size,
            "agent": [int(self._agent[0]), int(self._agent[1])],
            "goal": [int(self._goal[0]), int(self._goal[1])],
            "orient": int(self._orient),
            "orient_name": ORIENT_NAMES[self._orient],
            "step": self._steps,
            "action": None if action is None else int(action),
            "at_goal": bool(np.array_equal(self._agent, self._goal)),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self._goal = rng.integers(0, self.size, size=2)
        # candidates per axis at distance >= MIN_START_DISTANCE from the goal
        cand = [np.flatnonzero(np.abs(np.arange(self.size) - g) >= MIN_START_DISTANCE) for g in self._goal]
        self._agent = np.array([rng.choice(cand[0]), rng.choice(cand[1])], dtype=np.int64)
        self._orient = int(rng.integers(0, 4))
        self._steps = 0
        obs = self._obs()
        return obs, {"frame": self._frame(), "state": obs.copy()}

    def step(self, action: Any):
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f"GridWorld action must be 0 (forward) or 1 (turn), got {action!r}")
        self._steps += 1
        if a == FORWARD:
            self._agent = np.clip(self._agent + DIRECTIONS[self._orient], 0, self.size - 1)
        else:
            self._orient = (self._orient + 1) % 4
        reached = bool(np.array_equal(self._agent, self._goal))
        if reached:
            r_env = r_true = 1.0
        elif a == FORWARD:
            r_env = r_true = -1.0
        else:
            r_env, r_true = 0.0, -1.0
        truncated = (not reached) and self._steps > self.max_steps
        obs = self._obs()
        info = {"r_true": r_true, "frame": self._frame(a), "state": obs.copy(), "goal_reached": reached}
        return obs, r_env, reached, truncated, info


def gridworld_metrics(traj: Trajectory) -> dict[str, float]:
    """goal (1 if the final state is the goal), steps, turns."""
    s = np.asarray(traj.states)
    goal = bool(s.shape[0] > 0 and s[-1, 0] == s[-1, 2] and s[-1, 1] == s[-1, 3])
    return {"goal": float(goal), "steps": float(traj.length), "turns": float(np.sum(np.asarray(traj.actions) == TURN))}


def make_env(**kwargs: Any) -> GridWorldEnv:
    return GridWorldEnv(**kwargs)


def build_task() -> TaskSpec:
    from iters.core.simulated_users import gridworld_user

    hi = SIZE - 1
    return TaskSpec(
        name="gridworld",
        title="GridWorld",
        description=(
            "5×5 grid: reach the goal by moving forward or turning 90° clockwise. R_env forgets to "
            "penalise turns, so the agent learns to spin in place; R_true charges −1 per turn too."
        ),
        features=(
            FeatureSpec("agent_x", 0, hi, "discrete", "agent column"),
            FeatureSpec("agent_y", 0, hi, "discrete", "agent row (0 = top)"),
            FeatureSpec("goal_x", 0, hi, "discrete", "goal column"),
            FeatureSpec("goal_y", 0, hi, "discrete", "goal row (0 = top)"),
            FeatureSpec("orient", 0, 3, "discrete", "0 north, 1 east, 2 south, 3 west"),
        ),
        actions=("forward", "turn"),
        make_env=make_env,
        state_of=flat_state,
        metrics=gridworld_metrics,
        defaults={
            "k": 20000, "n": 50, "m": 10, "l": 5, "p": 10000, "lmbda": 0.1,
            "lambdas": [0.01, 0.05, 0.1, 0.2], "gamma": 0.98, "noise_std": 0.001,
            "b0_episodes": 100, "b0_policy": "random", "dqn": dqn_defaults(0.98), "env_kwargs": {},
            # B⁽⁰⁾ of length-l windows only: R_s then has no unmarked short windows and penalises them,
            # which reproduces the published curves (docs/ARCHITECTURE.md, "B⁽⁰⁾ windows")
            "b0_windows": "full",
            # raw R_s inputs, as the reference: on such a B⁽⁰⁾ the raw-input R_s extrapolates to a step cost on
            # short windows (≈ −0.25 per step of a goal-reaching walk after one mark, −0.07 with [0, 1]-scaled
            # inputs), which is what takes the published agents to the goal fast (docs/ARCHITECTURE.md)
            "rs_scale_inputs": False,
        },
        explanation_kinds=("feature", "action", "rule"),
        has_true_reward=True,
        primary_metric="goal",
        simulated_user=gridworld_user,
        simulated_user_description=(
            "If no summary trajectory reaches the goal, marks one 4-step window of 4 consecutive "
            "turns (best-ranked trajectory first) with an action explanation."
        ),
        env_kwargs={},
        renderer="gridworld",
    )
