"""A summary trajectory as the store keeps it and the API sends it (``steps`` + ``final``, features by
name) back to a :class:`~iters.core.spec.Trajectory`: what the user saw is what is learned from.

Numpy only: the worker, the API's send-time checks and the scripted REST client all read it.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .spec import Trajectory


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _features(features: dict[str, Any], names: Sequence[str]) -> list[float]:
    return [_num(features[n]) for n in names]


def trajectory_from_record(t: dict[str, Any], feature_names: Sequence[str]) -> Trajectory:
    """Rebuild a Trajectory from a stored/sent record: ``steps`` (features, action, rewards, frame) and
    ``final`` (the state after the last action); ``id`` and ``rank`` go to ``info``."""
    steps = t.get("steps") or []
    final = t.get("final") or {}
    states = [_features(s["features"], feature_names) for s in steps]
    states.append(_features(final["features"], feature_names) if final.get("features")
                  else states[-1] if states else [0.0] * len(feature_names))
    frames = [s.get("frame") or {} for s in steps] + [final.get("frame") or {}]
    return Trajectory(
        states=np.asarray(states, dtype=np.float32).reshape(len(states), len(feature_names)),
        actions=np.asarray([int(s["action"]) for s in steps], dtype=np.int64),
        env_rewards=np.asarray([_num(s.get("env_reward")) for s in steps], dtype=np.float64),
        true_rewards=np.asarray([_num(s.get("true_reward")) for s in steps], dtype=np.float64),
        train_rewards=np.asarray([_num(s.get("train_reward")) for s in steps], dtype=np.float64),
        frames=frames,
        info={"id": t.get("id"), "rank": t.get("rank")},
    )
