"""The feedback buffer B with mark counts M (paper Algorithm 1), vectorised over entries (numpy).

Similarity of a stored window to a mark compares the mark's important elements only:

- feature / action explanations: same length L, discrete elements (discrete features, actions)
  equal, continuous features within ``rtol * (high - low)`` of the feature's range (default
  0.005, i.e. 0.01 on a [-1, 1] feature: ten times the augmentation noise std 0.001, so a repeated
  mark finds the earlier augmented copies of itself, while e.g. a 0.1 lane offset does not match);
- rule explanations, ``rule_scope="marked"``: same L and the rule holds on the stored window's first
  L steps; ``rule_scope="window"`` (the reference's): the rule holds over all l step slots of the
  stored window, padding included, whatever its L (see :mod:`iters.core.augment`).

One iteration (:meth:`FeedbackBuffer.add_iteration`): for each mark, M_A = 1 + max M over the matching
entries that existed before this iteration (1 if none); every existing entry similar to any of this
iteration's marks gets +1 once; then each mark's augmented windows are appended with its M_A.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .atomic import atomic_path
from .encoding import WindowCodec
from .explanations import ActionExplanation, FeatureExplanation, RuleExplanation
from .rule_windows import check_scope, rule_of, windows_satisfy

DEFAULT_RTOL = 0.005
_CHUNK = 1 << 16
LOAD_HEADROOM = 1 << 16  # rows: six marks at p = 10,000


@dataclass
class AugmentedMark:
    """One mark of an iteration: its p augmented windows, its explanation, and its own encoded window."""

    windows: np.ndarray  # (p, size) float32
    explanation: object
    key_window: np.ndarray  # (size,)


class FeedbackBuffer:
    """B (``windows`` (N, size) float32) and M (``counts`` (N,) float32), with amortised growth."""

    def __init__(self, codec: WindowCodec, rtol: float = DEFAULT_RTOL, capacity: int = 1024,
                 rule_scope: str = "marked"):
        check_scope(rule_scope, "rule_scope")
        self.codec = codec
        self.rtol = float(rtol)
        self.rule_scope = rule_scope
        self._w = np.empty((max(1, capacity), codec.size), dtype=np.float32)
        self._m = np.empty(max(1, capacity), dtype=np.float32)
        self._n = 0
        self.last_changed = np.zeros(0, dtype=np.int64)  # rows the last add_iteration appended or re-counted
        ranges = (codec.highs - codec.lows).astype(np.float64)
        tol = np.zeros(codec.size)
        tol[:(codec.l + 1) * codec.d] = np.tile(np.where(codec.discrete_mask, 0.0, self.rtol * ranges),
                                                codec.l + 1)
        self._tol = tol  # per element; 0 means exact (|diff| < 0.5 on integer-valued elements)

    # --- storage ---
    def __len__(self) -> int:
        return self._n

    @property
    def windows(self) -> np.ndarray:
        return self._w[:self._n]

    @property
    def counts(self) -> np.ndarray:
        return self._m[:self._n]

    def _append(self, windows: np.ndarray, counts: np.ndarray | float) -> None:
        windows = np.asarray(windows, dtype=np.float32)
        if windows.ndim != 2 or windows.shape[1] != self.codec.size:
            raise ValueError(f"windows must have shape (N, {self.codec.size}), got {windows.shape}")
        k = windows.shape[0]
        if self._n + k > self._w.shape[0]:
            cap = max(self._n + k, 2 * self._w.shape[0])
            w = np.empty((cap, self.codec.size), dtype=np.float32)
            m = np.empty(cap, dtype=np.float32)
            w[:self._n] = self._w[:self._n]
            m[:self._n] = self._m[:self._n]
            self._w, self._m = w, m
        self._w[self._n:self._n + k] = windows
        self._m[self._n:self._n + k] = counts
        self._n += k

    def add_initial(self, windows: np.ndarray) -> None:
        """Append B⁽⁰⁾ windows with M = 0."""
        self._append(windows, 0.0)

    # --- Algorithm 1 ---
    def similar(self, key_window: np.ndarray, explanation: object, upto: int | None = None) -> np.ndarray:
        """bool (upto,): which of the first ``upto`` entries are similar to the mark ``key_window``."""
        n = self._n if upto is None else upto
        key = np.asarray(key_window, dtype=np.float32)
        if key.shape != (self.codec.size,):
            raise ValueError(f"key_window must have shape ({self.codec.size},), got {key.shape}")
        L = int(round(float(key[-1])))
        out = np.zeros(n, dtype=bool)
        if isinstance(explanation, RuleExplanation):
            rule = rule_of(explanation, self.codec)
            for i in range(0, n, _CHUNK):
                sub = self._w[i:min(n, i + _CHUNK)]
                if self.rule_scope == "window":
                    out[i:i + sub.shape[0]] = windows_satisfy(rule, sub, self.codec, "window")
                    continue
                same = np.flatnonzero(sub[:, -1] == L)
                if same.size:
                    out[i + same] = windows_satisfy(rule, sub[same], self.codec)
            return out
        if not isinstance(explanation, (FeatureExplanation, ActionExplanation)):
            raise TypeError(f"not an explanation: {explanation!r}")
        cols = np.flatnonzero(self.codec.important_mask(explanation, L))
        # exact elements hold integers (discrete features, actions, L): |diff| <= 0.25 means equal
        tol = np.where(self._tol[cols] == 0, 0.25, self._tol[cols]).astype(np.float32)
        kv = key[cols]
        for i in range(0, n, _CHUNK):
            diff = np.abs(self._w[i:min(n, i + _CHUNK)][:, cols] - kv)
            out[i:i + diff.shape[0]] = np.all(diff <= tol, axis=1)
        return out

    def add_iteration(self, marks: Sequence[AugmentedMark]) -> dict:
        """Apply one iteration of Algorithm 1 for this iteration's marks; returns stats.

        ``matched``: existing entries whose M was incremented; ``new``: windows appended;
        ``mark_counts``: M_A given to each mark's windows; ``matched_per_mark``: the existing entries similar
        to each mark (one similar to several marks is in each count, and re-counted once). ``last_changed``
        then holds the indices of the rows this call appended or re-counted (what an incremental R_s refit
        trains on).
        """
        n_old = self._n
        old_m = self._m[:n_old]
        hit = np.zeros(n_old, dtype=bool)
        m_as: list[float] = []
        per_mark: list[int] = []
        for mark in marks:  # a handful of marks; each is one vectorised pass over B
            sim = self.similar(mark.key_window, mark.explanation, upto=n_old)
            m_as.append(1.0 + (float(old_m[sim].max()) if sim.any() else 0.0))
            per_mark.append(int(sim.sum()))
            hit |= sim
        self._m[:n_old][hit] += 1.0
        new = 0
        for mark, m_a in zip(marks, m_as):
            self._append(mark.windows, m_a)
            new += int(np.asarray(mark.windows).shape[0])
        self.last_changed = np.concatenate([np.flatnonzero(hit), np.arange(n_old, self._n)])
        return {"matched": int(hit.sum()), "new": new, "mark_counts": m_as, "matched_per_mark": per_mark,
                "size": self._n}

    # --- persistence ---
    def digest(self) -> str:
        """SHA-256 of the windows and counts (what two buffers must share to be the same B and M)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.windows).data)
        h.update(np.ascontiguousarray(self.counts).data)
        return h.hexdigest()

    def save(self, path: str | os.PathLike) -> None:
        """Write ``windows``, ``counts`` and the layout to an .npz atomically."""
        with atomic_path(path) as tmp, open(tmp, "wb") as f:  # a file object: np.savez adds no suffix
            np.savez(f, windows=self.windows, counts=self.counts, l=self.codec.l, d=self.codec.d,
                     rtol=self.rtol, rule_scope=self.rule_scope)

    @classmethod
    def load(cls, path: str | os.PathLike, codec: WindowCodec) -> "FeedbackBuffer":
        """Read a buffer written by :meth:`save`; checks that it fits ``codec``'s layout."""
        with np.load(path) as z:
            l, d = int(z["l"]), int(z["d"])
            if (l, d) != (codec.l, codec.d):
                raise ValueError(f"buffer {path} was saved for l={l}, d={d}; codec has l={codec.l}, d={codec.d}")
            w, m = z["windows"], z["counts"]
            scope = str(z["rule_scope"]) if "rule_scope" in z.files else "marked"  # files before the option
            # room for an iteration's marks, so that appending them does not reallocate (and copy) all of B
            buf = cls(codec, rtol=float(z["rtol"]), capacity=w.shape[0] + LOAD_HEADROOM, rule_scope=scope)
            buf._append(w, m)
        return buf
