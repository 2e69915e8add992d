"""What a drafted mark will add to the feedback buffer, before it is submitted (numpy only, no torch).

Runs the worker's own :func:`~iters.core.augment.augment_mark` on the mark and Algorithm 1's similarity
(:meth:`~iters.core.buffer.FeedbackBuffer.similar`) against the buffer the iteration's feedback will update
(B after the previous iteration's feedback): a decoded sample of the p augmented windows, how many stored
windows the mark re-counts (M + 1) and the count M_A its own windows get. The worker draws the random
elements from the iteration's seed, so its windows differ from the sample in those elements only; with
other marks in the same submit a stored window similar to several of them still gets +1 once.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from iters.core.augment import augment_mark
from iters.core.buffer import AugmentedMark, FeedbackBuffer
from iters.core.encoding import WindowCodec

PREVIEW_SEED = 20_260_101


@dataclass(frozen=True)
class BufferEffect:
    """Algorithm 1 for one mark against the stored buffer."""

    buffer_size: int
    matched: int  # stored windows the mark re-counts
    matched_marked: int  # of those, windows from earlier marks (M > 0)
    m_a: float  # the count the mark's augmented windows get


def decoded_windows(codec: WindowCodec, windows: np.ndarray, action_names: tuple[str, ...]) -> list[dict[str, Any]]:
    """Each window as a feature table: its L steps (features, action) and the final state."""
    states, actions, lengths = codec.decode(windows)
    names = codec.feature_names
    out = []
    for w in range(len(windows)):
        L = int(lengths[w])
        steps = [{"features": {n: float(states[w, t, j]) for j, n in enumerate(names)},
                  "action": int(actions[w, t]),
                  "action_name": action_names[int(actions[w, t])] if 0 <= actions[w, t] < len(action_names) else "?"}
                 for t in range(L)]
        out.append({"length": L, "steps": steps,
                    "final": {n: float(states[w, L, j]) for j, n in enumerate(names)}})
    return out


def buffer_effect(buffer_path: Path, codec: WindowCodec, key_window: np.ndarray, explanation: object) -> BufferEffect:
    """How Algorithm 1 treats the mark against the buffer saved at ``buffer_path``."""
    buf = FeedbackBuffer.load(buffer_path, codec)
    sim = buf.similar(key_window, explanation)
    counts = buf.counts[sim]
    return BufferEffect(buffer_size=len(buf), matched=int(sim.sum()), matched_marked=int((counts > 0).sum()),
                        m_a=1.0 + (float(counts.max()) if counts.size else 0.0))


def preview_mark(states: np.ndarray, actions: np.ndarray, start: int, end: int, explanation: object,
                 codec: WindowCodec, p: int, noise_std: float, rule_scope: str, action_names: tuple[str, ...],
                 sample: int = 6) -> tuple[AugmentedMark, list[dict[str, Any]]]:
    """The mark augmented as the worker augments it, and ``sample`` of its windows decoded.

    Raises :class:`~iters.core.augment.MarkRejected` as the worker would.
    """
    rng = np.random.default_rng(PREVIEW_SEED)
    aug = augment_mark(states, actions, start, end, explanation, codec, p, rng, noise_std, rule_scope)
    return aug, decoded_windows(codec, aug.windows[:sample], action_names)
