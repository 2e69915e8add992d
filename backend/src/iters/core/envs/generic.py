"""Plug any discrete-action gymnasium env with a Box observation into ITERS (``task_from_gym``).

Also holds small helpers the built-in tasks share (DQN defaults, frame of a flat observation).
"""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

from iters.core.spec import FeatureSpec, SimulatedUser, TaskSpec, Trajectory

#: Infinite (or huge) observation bounds are clipped to ±this for window padding and augmentation.
DEFAULT_UNBOUNDED_RANGE = 10.0


class _MissingTrueReward(float):
    """``nan`` that equals itself, so that infos without R_true pass gymnasium's determinism check.

    Behaves as ``float("nan")`` everywhere else (``math.isnan``, ``np.isnan``, JSON ``NaN``).
    """

    def __eq__(self, other: object) -> bool:
        if isinstance(other, float) and math.isnan(other):
            return True
        return float.__eq__(self, other)  # type: ignore[return-value]

    def __ne__(self, other: object) -> bool:
        return not self.__eq__(other)

    __hash__ = float.__hash__


#: ``info["r_true"]`` of tasks without a true reward.
NO_TRUE_REWARD: float = _MissingTrueReward("nan")


def dqn_defaults(gamma: float) -> dict[str, Any]:
    """The reference code's SB3 DQN configuration (DESIGN §3)."""
    return {
        "policy_kwargs": {"net_arch": [256, 256]},
        "learning_rate": 5e-4,
        "buffer_size": 15000,
        "learning_starts": 200,
        "batch_size": 32,
        "train_freq": 1,
        "target_update_interval": 50,
        "gamma": gamma,
    }


def flat_state(obs: Any) -> np.ndarray:
    """A flat float32 feature vector of an observation."""
    return np.asarray(obs, dtype=np.float32).ravel()


class GymTaskWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Adds ``r_true`` (nan) and ``frame`` (the flat observation) to a plain gymnasium env's infos."""

    def __init__(self, env: gym.Env, feature_names: tuple[str, ...]):
        gym.utils.RecordConstructorArgs.__init__(self, feature_names=feature_names)
        gym.Wrapper.__init__(self, env)
        self._names = feature_names

    def _frame(self, obs: Any) -> dict[str, Any]:
        return {"features": dict(zip(self._names, flat_state(obs).tolist()))}

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "frame": self._frame(obs), "state": flat_state(obs)}

    def step(self, action: Any):
        obs, r, term, trunc, info = self.env.step(action)
        return obs, r, term, trunc, {**info, "r_true": NO_TRUE_REWARD, "frame": self._frame(obs),
                                     "state": flat_state(obs)}


def return_metrics(traj: Trajectory) -> dict[str, float]:
    """Metrics of a task without R_true: episode return (R_env) and length."""
    return {"return": float(np.sum(traj.env_rewards)), "length": float(traj.length)}


def _feature(f: tuple[Any, ...], kind: str) -> FeatureSpec:
    """``(name, low, high[, kind])`` as a FeatureSpec."""
    if not 3 <= len(f) <= 4:
        raise ValueError(f"a feature is a FeatureSpec or (name, low, high[, kind]), got {f!r}")
    return FeatureSpec(str(f[0]), float(f[1]), float(f[2]), f[3] if len(f) == 4 else kind)  # type: ignore[arg-type]


def task_from_gym(
    name: str,
    env_id: str,
    *,
    title: str | None = None,
    description: str = "",
    unbounded_range: float = DEFAULT_UNBOUNDED_RANGE,
    action_names: tuple[str, ...] | None = None,
    defaults: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    env_kwargs_schema: dict[str, dict[str, Any]] | None = None,
    features: Sequence[FeatureSpec | tuple[Any, ...]] | None = None,
    metrics: Callable[[Trajectory], dict[str, float]] | None = None,
    primary_metric: str | None = None,
    simulated_user: SimulatedUser | None = None,
    simulated_user_description: str = "",
    user_variants: dict[str, SimulatedUser] | None = None,
) -> TaskSpec:
    """Build a :class:`TaskSpec` for a gymnasium env with a ``Discrete`` action space and a ``Box`` observation.

    ``features`` names the flattened observation's components, one per component, each a
    :class:`FeatureSpec` or ``(name, low, high[, kind])``: the bounds window padding and augmentation draw
    within. Without it features are ``f0..f{d-1}`` with the space bounds, infinite or
    larger-than-``unbounded_range`` bounds clipped to ``±unbounded_range``. There is no R_true; ``metrics``
    (default: return and length) and an optional scripted ``simulated_user`` come from the caller; the UI
    shows the features as a table. ``env_kwargs_schema`` gives the JSON Schema bounds the env checks for
    each of its keyword arguments (``TaskSpec.env_kwargs_schema``; keys of ``env_kwargs`` only).
    """
    env_kwargs = dict(env_kwargs or {})
    unknown = sorted(set(env_kwargs_schema or {}) - set(env_kwargs))
    if unknown:
        raise ValueError(f"{env_id}: env_kwargs_schema names {', '.join(unknown)}, which env_kwargs does not "
                         "have (a run can set only the keyword arguments env_kwargs gives a default)")
    probe = gym.make(env_id, **env_kwargs)
    try:
        obs_space, act_space = probe.observation_space, probe.action_space
    finally:
        probe.close()
    if not isinstance(act_space, gym.spaces.Discrete):
        raise ValueError(f"{env_id}: ITERS needs a Discrete action space, got {act_space}")
    if not isinstance(obs_space, gym.spaces.Box):
        raise ValueError(f"{env_id}: ITERS needs a Box observation space, got {obs_space}")
    lo = np.clip(np.nan_to_num(obs_space.low.ravel().astype(np.float64), nan=-unbounded_range),
                 -unbounded_range, unbounded_range)
    hi = np.clip(np.nan_to_num(obs_space.high.ravel().astype(np.float64), nan=unbounded_range),
                 -unbounded_range, unbounded_range)
    integral = np.issubdtype(obs_space.dtype, np.integer)
    kind = "discrete" if integral else "continuous"
    if features is None:
        feats = tuple(FeatureSpec(f"f{i}", float(lo[i]), float(hi[i]), kind, f"observation component {i}")
                      for i in range(lo.shape[0]))
    else:
        feats = tuple(f if isinstance(f, FeatureSpec) else _feature(f, kind) for f in features)
        if len(feats) != lo.shape[0]:
            raise ValueError(f"{env_id}: the observation has {lo.shape[0]} components but {len(feats)} features "
                             "were given")
    n_act = int(act_space.n)
    if action_names is None:
        action_names = tuple(f"a{i}" for i in range(n_act))
    if len(action_names) != n_act:
        raise ValueError(f"{env_id}: {n_act} actions but {len(action_names)} action names")
    names = tuple(f.name for f in feats)

    def make_env(**kwargs: Any) -> gym.Env:
        return GymTaskWrapper(gym.make(env_id, **{**env_kwargs, **kwargs}), names)

    base_defaults: dict[str, Any] = {
        "k": 10000, "n": 10, "m": 10, "l": 5, "p": 1000, "lmbda": 0.1, "lambdas": [0.1],
        "gamma": 0.99, "noise_std": 0.001, "b0_episodes": 100, "b0_policy": "random",
        "dqn": dqn_defaults(0.99), "env_kwargs": env_kwargs,
    }
    if defaults:
        base_defaults.update(defaults)
        base_defaults["dqn"] = {**dqn_defaults(base_defaults["gamma"]), **defaults.get("dqn", {})}
    return TaskSpec(
        name=name,
        title=title or env_id,
        description=description or f"gymnasium {env_id} (generic plug-in, no true reward)",
        features=feats,
        actions=tuple(action_names),
        make_env=make_env,
        state_of=flat_state,
        metrics=metrics or return_metrics,
        defaults=base_defaults,
        explanation_kinds=("feature", "action", "rule"),
        has_true_reward=False,
        primary_metric=primary_metric or "return",
        simulated_user=simulated_user,
        simulated_user_description=simulated_user_description,
        user_variants=dict(user_variants or {}),
        env_kwargs=env_kwargs,
        env_kwargs_schema=dict(env_kwargs_schema or {}),
        renderer="table",
    )
