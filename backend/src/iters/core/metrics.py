"""Small vectorised helpers shared by task metrics, true rewards and simulated users (numpy only)."""
from __future__ import annotations

import numpy as np

#: A lane change is an ego ``y`` change larger than this between consecutive steps, in the
#: normalised Kinematics units of highway-env (y range ±16 m for 4 lanes → one lane = 0.25;
#: 0.1 = 1.6 m). Measured on highway-fast-v0: a lane change moves y by ≈0.23–0.25 within one
#: policy step, lane keeping jitters by ≤0.03, so each lane change counts exactly once.
LANE_CHANGE_THRESHOLD = 0.1


def trailing_count(flags: np.ndarray, window: int) -> np.ndarray:
    """``out[t] = sum(flags[max(0, t-window+1) : t+1])`` for every t (window includes ``t``)."""
    f = np.asarray(flags, dtype=np.int64).ravel()
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    c = np.concatenate([[0], np.cumsum(f)])
    t = np.arange(f.shape[0])
    return c[t + 1] - c[np.maximum(t + 1 - window, 0)]


def window_counts(flags: np.ndarray, window: int) -> np.ndarray:
    """Counts of ``flags`` in every full window ``[s, s+window)``; one partial window if shorter."""
    f = np.asarray(flags, dtype=np.int64).ravel()
    if f.shape[0] <= window:
        return np.array([int(f.sum())], dtype=np.int64)
    c = np.concatenate([[0], np.cumsum(f)])
    return c[window:] - c[:-window]


def lane_change_flags(y: np.ndarray, threshold: float = LANE_CHANGE_THRESHOLD) -> np.ndarray:
    """``flags[t]`` is True when the ego y changed by more than ``threshold`` during step t.

    ``y`` holds the ego y of the T+1 states of a trajectory; the result has T entries.
    """
    y = np.asarray(y, dtype=np.float64).ravel()
    return np.abs(np.diff(y)) > threshold
