"""Augmentation A(T) of one marked window (paper §3.2), numpy only.

Feature / action explanations: the important elements (:func:`~iters.core.encoding.important_mask`)
are kept - continuous ones plus N(0, noise_std) noise (not clipped), discrete ones exactly - and every
other element is drawn uniformly within the task bounds. Rule explanations: p random windows of the
mark's length that satisfy the rule, by vectorised rejection sampling in batches, then (if acceptance
is low) a constructive fallback that always terminates. The length element L is always kept.
"""
from __future__ import annotations

import numpy as np

from .buffer import AugmentedMark
from .encoding import WindowCodec
from .explanations import ActionExplanation, FeatureExplanation, RuleExplanation
from .rules import Rule, parse_rule

REJECTION_BATCH = 4096
MAX_REJECTION_BATCHES = 8
MIN_ACCEPTANCE = 0.01  # below this acceptance in a batch, go straight to the constructive fallback
CONSTRUCTIVE_PASSES = 2
CONSTRUCTIVE_TRIES = 8  # redraws per element and pass for rows where the rule rejected the change


def windows_satisfy(rule: Rule, windows: np.ndarray, codec: WindowCodec) -> np.ndarray:
    """Whether the rule holds on each encoded window (its first L steps), bool (N,)."""
    states, actions, lengths = codec.decode(windows)
    return rule.evaluate(states, actions, lengths, codec.feature_index)


def _rule_of(explanation: RuleExplanation, codec: WindowCodec) -> Rule:
    return parse_rule(explanation.rule, codec.feature_names)


def augment(window: np.ndarray, explanation: object, codec: WindowCodec, p: int,
            rng: np.random.Generator, noise_std: float = 0.001) -> np.ndarray:
    """p augmented copies (p, size) float32 of an encoded marked window, per its explanation."""
    window = np.asarray(window, dtype=np.float32)
    if window.shape != (codec.size,):
        raise ValueError(f"expected one encoded window of size {codec.size}, got shape {window.shape}")
    if p < 0:
        raise ValueError(f"p must be >= 0, got {p}")
    L = int(round(float(window[-1])))
    if not 1 <= L <= codec.l:
        raise ValueError(f"window length element {window[-1]} is not in 1..{codec.l}")
    if isinstance(explanation, RuleExplanation):
        return _augment_rule(window, _rule_of(explanation, codec), codec, L, p, rng)
    if not isinstance(explanation, (FeatureExplanation, ActionExplanation)):
        raise TypeError(f"not an explanation: {explanation!r}")
    mask = codec.important_mask(explanation, L)
    out = codec.random_windows(p, L, rng)
    out[:, mask] = window[mask]
    noisy = mask & codec.continuous
    if noise_std > 0 and noisy.any():
        out[:, noisy] += rng.normal(0.0, noise_std, size=(p, int(noisy.sum()))).astype(np.float32)
    return out


def _augment_rule(window: np.ndarray, rule: Rule, codec: WindowCodec, L: int, p: int,
                  rng: np.random.Generator) -> np.ndarray:
    if not windows_satisfy(rule, window[None], codec)[0]:
        raise ValueError(f"the marked steps do not satisfy their rule {rule.text!r}; "
                         "a rule explanation must hold on the marked window")
    parts: list[np.ndarray] = []
    need = p
    batch = max(min(p, REJECTION_BATCH), 256)
    for _ in range(MAX_REJECTION_BATCHES):
        if need <= 0:
            break
        cand = codec.random_windows(batch, L, rng)
        ok = windows_satisfy(rule, cand, codec)
        got = cand[ok][:need]
        parts.append(got)
        need -= got.shape[0]
        if ok.mean() < MIN_ACCEPTANCE:
            break
    if need > 0:
        parts.append(constructive_samples(window, rule, codec, L, need, rng))
    out = np.concatenate(parts, axis=0) if parts else np.empty((0, codec.size), dtype=np.float32)
    return out[rng.permutation(out.shape[0])]


def constructive_samples(window: np.ndarray, rule: Rule, codec: WindowCodec, L: int, q: int,
                         rng: np.random.Generator, passes: int = CONSTRUCTIVE_PASSES,
                         tries: int = CONSTRUCTIVE_TRIES) -> np.ndarray:
    """q windows satisfying ``rule``, grown from copies of the (satisfying) marked window.

    Elements the rule cannot see (final state, padding) are randomised at once; then, position by
    position in random order, each element is re-drawn for all q copies and the new value is kept
    only where the rule still holds (rejected rows retry up to ``tries`` times). Invariant: every
    row satisfies the rule; cost is at most passes * tries * L * (d + 1) vectorised evaluations.
    """
    d, l = codec.d, codec.l
    x = np.tile(window, (q, 1))
    fresh = codec.random_windows(q, L, rng)
    step_elems = np.concatenate([np.arange(L * d), (l + 1) * d + np.arange(L)])
    free = np.ones(codec.size, dtype=bool)
    free[step_elems] = False
    free[-1] = False
    x[:, free] = fresh[:, free]
    for _ in range(passes):
        for k in rng.permutation(step_elems):
            pending = np.arange(q)
            for _ in range(tries):  # re-draw where rejected, on the still-unchanged rows only
                old = x[pending, k].copy()
                x[pending, k] = draw_element(codec, int(k), pending.size, rng)
                bad = ~windows_satisfy(rule, x[pending], codec)
                x[pending[bad], k] = old[bad]
                pending = pending[bad]
                if pending.size == 0:
                    break
    return x


def draw_element(codec: WindowCodec, k: int, q: int, rng: np.random.Generator) -> np.ndarray:
    """q uniform draws for element k of a window: an action id, or a state feature (k % d)."""
    if k >= (codec.l + 1) * codec.d:
        return rng.integers(0, codec.n_actions, size=q).astype(np.float32)
    f = k % codec.d
    lo, hi = float(codec.lows[f]), float(codec.highs[f])
    if codec.discrete_mask[f]:
        return rng.integers(int(np.ceil(lo)), int(np.floor(hi)) + 1, size=q).astype(np.float32)
    return rng.uniform(lo, hi, size=q).astype(np.float32)


def augment_mark(states: np.ndarray, actions: np.ndarray, start: int, end: int, explanation: object,
                 codec: WindowCodec, p: int, rng: np.random.Generator,
                 noise_std: float = 0.001) -> AugmentedMark:
    """Encode the inclusive step range [start, end] of a trajectory and augment it.

    ``states`` (T+1, d) and ``actions`` (T,) are the trajectory's; the segment's final state is
    ``states[end + 1]``.
    """
    t = len(actions)
    if not (0 <= start <= end < t):
        raise ValueError(f"mark steps {start}..{end} are outside the trajectory's {t} steps")
    if end - start + 1 > codec.l:
        raise ValueError(f"a mark covers at most l={codec.l} steps, got {end - start + 1}")
    key = codec.encode_segment(np.asarray(states)[start:end + 2], np.asarray(actions)[start:end + 1], rng)
    return AugmentedMark(augment(key, explanation, codec, p, rng, noise_std), explanation, key)
