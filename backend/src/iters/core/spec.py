"""Task specifications: what ITERS needs to know about an environment, and the trajectory record.

Everything here is numpy-only so that the API process can describe environments without torch.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Protocol, Sequence

import numpy as np

from .explanations import MarkSpec

__all__ = ["FeatureSpec", "MarkSpec", "SimulatedUser", "TaskSpec", "Trajectory"]

ExplanationKind = Literal["feature", "action", "rule"]
FeatureKind = Literal["discrete", "continuous"]


@dataclass(frozen=True)
class FeatureSpec:
    """One component of the per-step state vector used in feedback windows."""

    name: str
    low: float
    high: float
    kind: FeatureKind
    description: str = ""


@dataclass
class Trajectory:
    """One episode, as shown to the user and as encoded into windows.

    ``states`` has T+1 rows (the state before each action plus the final state).
    ``frames`` holds, per state, a JSON-able dict with what a UI needs to draw that step.
    """

    states: np.ndarray  # (T+1, d) float32
    actions: np.ndarray  # (T,) int64
    env_rewards: np.ndarray  # (T,) float
    true_rewards: np.ndarray  # (T,) float (nan where the task has no R_true)
    train_rewards: np.ndarray  # (T,) float (reward the agent was trained on: R_env + lambda * R_s)
    frames: list[dict[str, Any]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


class SimulatedUser(Protocol):
    """The paper's scripted users: given the summary trajectories, return marks."""

    def __call__(self, trajectories: Sequence[Trajectory], l: int) -> list["MarkSpec"]: ...


@dataclass(frozen=True)
class TaskSpec:
    """An environment plug-in: features, actions, rewards, metrics, defaults and an optional user.

    ``make_env(**env_kwargs)`` builds a gymnasium env whose ``step`` info carries ``r_true`` (when the
    task has R_true) and ``state`` (the feature vector of the new state); ``state_of(obs, env)`` maps an
    observation to the feature vector. ``metrics(traj)`` returns the task metrics of one trajectory
    (e.g. ``goal``, ``lane_changes_per_window``, ``orders_per_week``).
    """

    name: str
    title: str
    description: str
    features: tuple[FeatureSpec, ...]
    actions: tuple[str, ...]
    make_env: Callable[..., Any]
    state_of: Callable[[Any], np.ndarray]
    metrics: Callable[[Trajectory], dict[str, float]]
    defaults: dict[str, Any]
    explanation_kinds: tuple[ExplanationKind, ...] = ("feature", "action", "rule")
    has_true_reward: bool = True
    primary_metric: str | None = None
    simulated_user: SimulatedUser | None = None
    simulated_user_description: str = ""
    # other scripted users the task offers, by name (RunParams.simulated_user, `iters reproduce --user NAME`)
    user_variants: dict[str, SimulatedUser] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    # JSON Schema keywords a kwarg's value must meet beyond its default's type, as ``make_env`` checks them
    # (e.g. {"demand_mean": {"minimum": 0}}): the API's OpenAPI schema says them
    env_kwargs_schema: dict[str, dict[str, Any]] = field(default_factory=dict)
    renderer: str = "table"  # which UI player draws it: gridworld | highway | inventory | table

    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    @property
    def n_features(self) -> int:
        return len(self.features)

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    @property
    def user_names(self) -> list[str]:
        """Names :meth:`user` accepts: ``"default"`` (when the task has a user) first, then the variants."""
        return (["default"] if self.simulated_user is not None else []) + sorted(self.user_variants)

    def user(self, name: str = "default") -> SimulatedUser:
        """The simulated user called ``name``: ``"default"`` is :attr:`simulated_user`, others come from
        :attr:`user_variants`. Raises ``ValueError`` naming the choices when there is no such user."""
        if name == "default" and self.simulated_user is not None:
            return self.simulated_user
        if name in self.user_variants:
            return self.user_variants[name]
        raise ValueError(f"task {self.name!r} has no simulated user {name!r}"
                         f" (choices: {', '.join(self.user_names) or 'none'})")

    def window_size(self, l: int) -> int:
        """Size of an encoded window for marks of at most ``l`` steps: (l+1)*|s| + l + 1."""
        return (l + 1) * self.n_features + l + 1

    def feature_index(self, name: str) -> int:
        return self.feature_names.index(name)

    @property
    def lows(self) -> np.ndarray:
        return np.array([f.low for f in self.features], dtype=np.float32)

    @property
    def highs(self) -> np.ndarray:
        return np.array([f.high for f in self.features], dtype=np.float32)

    @property
    def discrete_mask(self) -> np.ndarray:
        return np.array([f.kind == "discrete" for f in self.features], dtype=bool)
