"""Window encoding of trajectory segments (DESIGN §3), numpy only.

Layout of a window for a segment of length L <= l, size ``(l+1)*d + l + 1``::

    [ s_0 .. s_{L-1}, s_L (final state), random states x (l-L) | a_0 .. a_{L-1}, random actions x (l-L) | L ]

States are flattened row-major (row j = state j). Padding is drawn uniformly within the task's feature
bounds (discrete features as integers in [low, high]) and action ids in [0, n_actions).
:class:`WindowCodec` holds the task bounds; the free functions take them explicitly.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Iterable, Mapping, Protocol, Sequence

import numpy as np

from .explanations import ActionExplanation, FeatureExplanation, RuleExplanation

if TYPE_CHECKING:
    from .spec import Trajectory


class TaskLike(Protocol):
    """What the codec needs from a :class:`~iters.core.spec.TaskSpec`."""

    @property
    def feature_names(self) -> tuple[str, ...]: ...
    @property
    def lows(self) -> np.ndarray: ...
    @property
    def highs(self) -> np.ndarray: ...
    @property
    def discrete_mask(self) -> np.ndarray: ...
    @property
    def n_actions(self) -> int: ...


def window_size(l: int, d: int) -> int:
    """Length of an encoded window: (l+1)*d + l + 1."""
    return (l + 1) * d + l + 1


def random_states(shape: tuple[int, ...], lows: np.ndarray, highs: np.ndarray,
                  discrete_mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Uniform states of ``shape + (d,)`` within bounds; discrete features are integers in [low, high]."""
    lows = np.asarray(lows, dtype=np.float64)
    highs = np.asarray(highs, dtype=np.float64)
    disc = np.asarray(discrete_mask, dtype=bool)
    u = rng.random(tuple(shape) + (lows.shape[0],))
    cont = lows + u * (highs - lows)
    ilo = np.ceil(lows)
    ints = np.minimum(np.floor(ilo + u * (np.floor(highs) - ilo + 1)), np.floor(highs))
    return np.where(disc, ints, cont).astype(np.float32)


def random_actions(shape: tuple[int, ...], n_actions: int, rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, n_actions, size=shape).astype(np.float32)


def encode_batch(states: np.ndarray, actions: np.ndarray, lengths: np.ndarray, l: int,
                 lows: np.ndarray, highs: np.ndarray, discrete_mask: np.ndarray, n_actions: int,
                 rng: np.random.Generator) -> np.ndarray:
    """Encode N segments: states (N, l+1, d) (rows 0..L valid), actions (N, l) (0..L-1 valid), lengths (N,).

    Rows beyond each segment's length are replaced by random padding. Returns (N, size) float32.
    """
    states = np.asarray(states, dtype=np.float32)
    actions = np.asarray(actions)
    lengths = np.asarray(lengths, dtype=np.int64)
    n, d = states.shape[0], states.shape[2]
    if states.shape[1] != l + 1 or actions.shape != (n, l) or lengths.shape != (n,):
        raise ValueError(f"encode_batch expects states (N, {l + 1}, d), actions (N, {l}), lengths (N,); got "
                         f"{states.shape}, {actions.shape}, {lengths.shape}")
    if n and (lengths.min() < 1 or lengths.max() > l):
        raise ValueError(f"segment lengths must be in 1..{l}, got {lengths.min()}..{lengths.max()}")
    out = np.empty((n, window_size(l, d)), dtype=np.float32)
    s_out = out[:, :(l + 1) * d].reshape(n, l + 1, d)
    a_out = out[:, (l + 1) * d:-1]
    pad_s = np.arange(l + 1)[None, :] > lengths[:, None]
    pad_a = np.arange(l)[None, :] >= lengths[:, None]
    s_out[...] = np.where(pad_s[..., None], random_states((n, l + 1), lows, highs, discrete_mask, rng), states)
    a_out[...] = np.where(pad_a, random_actions((n, l), n_actions, rng), actions)
    out[:, -1] = lengths
    return out


def encode_segment(states: np.ndarray, actions: np.ndarray, l: int, lows: np.ndarray, highs: np.ndarray,
                   discrete_mask: np.ndarray, n_actions: int, rng: np.random.Generator) -> np.ndarray:
    """Encode one segment: states (L+1, d) including the final state, actions (L,). Returns (size,)."""
    states = np.asarray(states, dtype=np.float32)
    actions = np.asarray(actions)
    L = actions.shape[0]
    if states.ndim != 2 or states.shape[0] != L + 1:
        raise ValueError(f"a segment of {L} actions needs {L + 1} states (incl. the final one); "
                         f"got states of shape {states.shape}")
    if not 1 <= L <= l:
        raise ValueError(f"segment length must be in 1..{l}, got {L}")
    d = states.shape[1]
    s = np.zeros((1, l + 1, d), dtype=np.float32)
    s[0, :L + 1] = states
    a = np.zeros((1, l), dtype=np.float32)
    a[0, :L] = actions
    return encode_batch(s, a, np.array([L]), l, lows, highs, discrete_mask, n_actions, rng)[0]


def decode(windows: np.ndarray, l: int, d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse layout: windows (N, size) -> states (N, l+1, d), actions (N, l) int64, lengths (N,) int64.

    Views into ``windows`` where possible (states); padding rows are returned as stored.
    """
    windows = np.asarray(windows)
    if windows.ndim == 1:
        windows = windows[None]
    if windows.shape[1] != window_size(l, d):
        raise ValueError(f"window size {windows.shape[1]} != (l+1)*d+l+1 = {window_size(l, d)} for l={l}, d={d}")
    n = windows.shape[0]
    states = windows[:, :(l + 1) * d].reshape(n, l + 1, d)
    actions = np.rint(windows[:, (l + 1) * d:-1]).astype(np.int64)
    lengths = np.rint(windows[:, -1]).astype(np.int64)
    return states, actions, lengths


def important_mask(explanation: object, L: int, l: int, d: int,
                   feature_index: Mapping[str, int]) -> np.ndarray:
    """Which window elements an explanation fixes (bool (size,)); the length element is always fixed.

    Feature: that feature in state rows 0..L (the marked states and the final state). Action: actions
    0..L-1. Rule: nothing fixed (rule marks are matched by evaluating the rule).
    """
    mask = np.zeros(window_size(l, d), dtype=bool)
    mask[-1] = True
    if isinstance(explanation, FeatureExplanation):
        for name in explanation.features:
            if name not in feature_index:
                raise ValueError(f"unknown feature {name!r}; known: {', '.join(feature_index)}")
            mask[np.arange(L + 1) * d + feature_index[name]] = True
    elif isinstance(explanation, ActionExplanation):
        mask[(l + 1) * d:(l + 1) * d + L] = True
    elif not isinstance(explanation, RuleExplanation):
        raise TypeError(f"not an explanation: {explanation!r}")
    return mask


class WindowCodec:
    """Encodes windows for one task and maximum mark length ``l`` (bounds, kinds, action count)."""

    def __init__(self, task: TaskLike, l: int):
        if l < 1:
            raise ValueError(f"l must be >= 1, got {l}")
        self.l = int(l)
        self.feature_names: tuple[str, ...] = tuple(task.feature_names)
        self.lows = np.asarray(task.lows, dtype=np.float32)
        self.highs = np.asarray(task.highs, dtype=np.float32)
        self.discrete_mask = np.asarray(task.discrete_mask, dtype=bool)
        self.n_actions = int(task.n_actions)
        # names a rule may use for the actions (their numbers), when the task has them
        self.action_names: tuple[str, ...] = tuple(getattr(task, "actions", None) or ())
        self.d = len(self.feature_names)
        bad = [f for f, lo, hi in zip(self.feature_names, self.lows, self.highs)
               if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi)]
        if bad:
            raise ValueError(f"features {bad} need finite bounds low <= high: window padding is drawn "
                             "uniformly within them")
        self.size = window_size(self.l, self.d)
        self.feature_index: dict[str, int] = {f: i for i, f in enumerate(self.feature_names)}
        # per-element kind: True where the element is continuous (only continuous state features)
        self.continuous = np.zeros(self.size, dtype=bool)
        self.continuous[:(self.l + 1) * self.d] = np.tile(~self.discrete_mask, self.l + 1)
        self.actions_slice = slice((self.l + 1) * self.d, (self.l + 1) * self.d + self.l)

    # --- encoding ---
    def encode_segment(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return encode_segment(states, actions, self.l, self.lows, self.highs, self.discrete_mask,
                              self.n_actions, rng)

    def encode_batch(self, states: np.ndarray, actions: np.ndarray, lengths: np.ndarray,
                     rng: np.random.Generator) -> np.ndarray:
        return encode_batch(states, actions, lengths, self.l, self.lows, self.highs, self.discrete_mask,
                            self.n_actions, rng)

    def decode(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return decode(windows, self.l, self.d)

    def random_windows(self, n: int, length: int | np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """n fully random windows (every element within bounds) with the given length(s)."""
        out = np.empty((n, self.size), dtype=np.float32)
        out[:, :(self.l + 1) * self.d] = random_states(
            (n, self.l + 1), self.lows, self.highs, self.discrete_mask, rng).reshape(n, -1)
        out[:, self.actions_slice] = random_actions((n, self.l), self.n_actions, rng)
        out[:, -1] = length
        return out

    def important_mask(self, explanation: object, L: int) -> np.ndarray:
        return important_mask(explanation, L, self.l, self.d, self.feature_index)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of every window element: state bounds, actions 0..n_actions-1, L 0..l."""
        states = (self.l + 1) * self.d
        low = np.zeros(self.size, dtype=np.float32)
        high = np.empty(self.size, dtype=np.float32)
        low[:states], high[:states] = np.tile(self.lows, self.l + 1), np.tile(self.highs, self.l + 1)
        high[self.actions_slice] = max(self.n_actions - 1, 1)
        high[-1] = self.l
        return low, high

    # --- windows of trajectories ---
    def segment_windows(self, states: np.ndarray, actions: np.ndarray, starts: np.ndarray,
                        lengths: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Windows of the segments [start, start+L) of one trajectory (states (T+1,d), actions (T,))."""
        states = np.asarray(states, dtype=np.float32)
        actions = np.asarray(actions)
        starts = np.asarray(starts, dtype=np.int64)
        lengths = np.asarray(lengths, dtype=np.int64)
        t = actions.shape[0]
        if starts.size and (starts.min() < 0 or (starts + lengths).max() > t):
            raise ValueError(f"segments exceed the trajectory's {t} steps")
        si = np.minimum(starts[:, None] + np.arange(self.l + 1)[None, :], t)
        ai = np.minimum(starts[:, None] + np.arange(self.l)[None, :], max(t - 1, 0))
        return self.encode_batch(states[si], actions[ai], lengths, rng)

    def trajectory_windows(self, traj: "Trajectory", rng: np.random.Generator,
                           lengths: Iterable[int] | None = None) -> np.ndarray:
        """All windows of a trajectory: every start and every length in ``lengths`` (default 1..l)."""
        lens = np.asarray(list(range(1, self.l + 1) if lengths is None else lengths), dtype=np.int64)
        t = int(np.asarray(traj.actions).shape[0])
        lens = lens[(lens >= 1) & (lens <= min(self.l, t))]
        if lens.size == 0:
            return np.empty((0, self.size), dtype=np.float32)
        counts = t - lens + 1
        all_lens = np.repeat(lens, counts)
        offsets = np.arange(all_lens.size) - np.repeat(np.cumsum(counts) - counts, counts)
        return self.segment_windows(traj.states, traj.actions, offsets, all_lens, rng)


def trajectory_windows(traj: "Trajectory", codec: WindowCodec, rng: np.random.Generator,
                       lengths: Iterable[int] | None = None) -> np.ndarray:
    """Free-function form of :meth:`WindowCodec.trajectory_windows` (windows for B⁽⁰⁾)."""
    return codec.trajectory_windows(traj, rng, lengths)
