"""Augmentation A(T) of one marked window (paper §3.2), numpy only.

Feature / action explanations: the important elements (:func:`~iters.core.encoding.important_mask`)
are kept - continuous ones plus N(0, noise_std) noise (not clipped), discrete ones exactly - and every
other element is drawn uniformly within the task bounds. Rule explanations: p random windows of the
mark's length that satisfy the rule, by vectorised rejection sampling in batches, then (if acceptance
is low) a constructive fallback that always terminates. The length element L is always kept.

Rule scope (where a rule is evaluated on an encoded window): ``"marked"`` - over the window's first L
steps, the steps the user marked; ``"window"`` - over all l step slots, random padding included (what
the reference implementation does: its rule check reads every action column). With ``"window"`` a
shorter window of the same behaviour matches when its random padding completes the pattern, so R_s
learns a penalty on every prefix of the pattern in proportion to the chance that it completes it.

A mark that cannot be learned from as given (steps outside its trajectory, a rule that does not hold on
the marked steps, an unknown feature...) raises :class:`MarkRejected`: the person's input, not a fault.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .buffer import AugmentedMark
from .encoding import WindowCodec
from .explanations import ActionExplanation, FeatureExplanation, RuleExplanation
from .rule_windows import RULE_SCOPES, rule_of, windows_satisfy
from .rules import Rule, RuleError

__all__ = ["RULE_SCOPES", "MarkRejected", "augment", "augment_mark", "augment_marks", "check_mark",
           "constructive_samples", "draw_element", "windows_satisfy"]

REJECTION_BATCH = 4096
MAX_REJECTION_BATCHES = 8
MIN_ACCEPTANCE = 0.01  # below this acceptance in a batch, go straight to the constructive fallback
CONSTRUCTIVE_PASSES = 2
CONSTRUCTIVE_TRIES = 8  # redraws per element and pass for rows where the rule rejected the change


class MarkRejected(ValueError):
    """A mark the core cannot learn from as given; ``reason`` says what to fix.

    ``index`` is the mark's position in the marks given to :func:`augment_marks` (None for a single
    mark); ``others`` holds the further marks of the same call that were rejected too.
    """

    def __init__(self, reason: str, index: int | None = None) -> None:
        super().__init__(reason if index is None else f"mark {index}: {reason}")
        self.reason = reason
        self.index = index
        self.others: list[MarkRejected] = []


def augment(window: np.ndarray, explanation: object, codec: WindowCodec, p: int,
            rng: np.random.Generator, noise_std: float = 0.001, rule_scope: str = "marked") -> np.ndarray:
    """p augmented copies (p, size) float32 of an encoded marked window, per its explanation.

    Rule explanations: copies satisfy the rule in ``rule_scope`` (see the module docstring).
    """
    window = np.asarray(window, dtype=np.float32)
    if window.shape != (codec.size,):
        raise ValueError(f"expected one encoded window of size {codec.size}, got shape {window.shape}")
    if p < 0:
        raise ValueError(f"p must be >= 0, got {p}")
    L = int(round(float(window[-1])))
    if not 1 <= L <= codec.l:
        raise ValueError(f"window length element {window[-1]} is not in 1..{codec.l}")
    if isinstance(explanation, RuleExplanation):
        return _augment_rule(window, rule_of(explanation, codec), codec, L, p, rng, rule_scope)
    if not isinstance(explanation, (FeatureExplanation, ActionExplanation)):
        raise TypeError(f"not an explanation: {explanation!r}")
    if isinstance(explanation, FeatureExplanation):
        unknown = [f for f in explanation.features if f not in codec.feature_names]
        if unknown:
            raise MarkRejected(f"unknown feature(s) {', '.join(map(repr, unknown))}; "
                               f"known features: {', '.join(codec.feature_names)}")
    mask = codec.important_mask(explanation, L)
    out = codec.random_windows(p, L, rng)
    out[:, mask] = window[mask]
    noisy = mask & codec.continuous
    if noise_std > 0 and noisy.any():
        out[:, noisy] += rng.normal(0.0, noise_std, size=(p, int(noisy.sum()))).astype(np.float32)
    return out


def _augment_rule(window: np.ndarray, rule: Rule, codec: WindowCodec, L: int, p: int,
                  rng: np.random.Generator, scope: str = "marked") -> np.ndarray:
    if not windows_satisfy(rule, window[None], codec)[0]:
        raise MarkRejected(f"the marked steps do not satisfy their rule {rule.text!r}; "
                         "a rule explanation must hold on the marked window")
    if scope == "window":
        window = _padding_that_satisfies(window, rule, codec, L, rng)
    parts: list[np.ndarray] = []
    need = p
    batch = max(min(p, REJECTION_BATCH), 256)
    for _ in range(MAX_REJECTION_BATCHES):
        if need <= 0:
            break
        cand = codec.random_windows(batch, L, rng)
        ok = windows_satisfy(rule, cand, codec, scope)
        got = cand[ok][:need]
        parts.append(got)
        need -= got.shape[0]
        if ok.mean() < MIN_ACCEPTANCE:
            break
    if need > 0:
        parts.append(constructive_samples(window, rule, codec, L, need, rng, scope=scope))
    out = np.concatenate(parts, axis=0) if parts else np.empty((0, codec.size), dtype=np.float32)
    return out[rng.permutation(out.shape[0])]


def _padding_that_satisfies(window: np.ndarray, rule: Rule, codec: WindowCodec, L: int,
                            rng: np.random.Generator) -> np.ndarray:
    """The marked window with its padding re-drawn until the rule holds over all l slots."""
    if L == codec.l or windows_satisfy(rule, window[None], codec, "window")[0]:
        return window
    cand = codec.random_windows(REJECTION_BATCH, L, rng)
    kept = np.zeros(codec.size, dtype=bool)
    kept[:(L + 1) * codec.d] = True  # the marked states and the final state
    kept[(codec.l + 1) * codec.d:(codec.l + 1) * codec.d + L] = True
    cand[:, kept] = window[kept]
    ok = np.flatnonzero(windows_satisfy(rule, cand, codec, "window"))
    if ok.size == 0:
        raise MarkRejected(f"no padding of the {L} marked steps makes {rule.text!r} hold over the whole "
                         f"{codec.l}-step window; use rule scope 'marked' or mark {codec.l} steps")
    return cand[ok[0]]


def constructive_samples(window: np.ndarray, rule: Rule, codec: WindowCodec, L: int, q: int,
                         rng: np.random.Generator, passes: int = CONSTRUCTIVE_PASSES,
                         tries: int = CONSTRUCTIVE_TRIES, scope: str = "marked") -> np.ndarray:
    """q windows satisfying ``rule`` (in ``scope``), grown from copies of the satisfying marked window.

    Elements the rule cannot see (final state, and padding in scope "marked") are randomised at
    once; then, position by position in random order, each element is re-drawn for all q copies and
    the new value is kept only where the rule still holds (rejected rows retry up to ``tries``
    times). Invariant: every row satisfies the rule; cost is at most passes * tries * steps * (d + 1)
    vectorised evaluations.
    """
    d, l = codec.d, codec.l
    x = np.tile(window, (q, 1))
    fresh = codec.random_windows(q, L, rng)
    seen = l if scope == "window" else L
    step_elems = np.concatenate([np.arange(seen * d), (l + 1) * d + np.arange(seen)])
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
                bad = ~windows_satisfy(rule, x[pending], codec, scope)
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
                 noise_std: float = 0.001, rule_scope: str = "marked") -> AugmentedMark:
    """Encode the inclusive step range [start, end] of a trajectory and augment it.

    ``states`` (T+1, d) and ``actions`` (T,) are the trajectory's; the segment's final state is
    ``states[end + 1]``.
    """
    t = len(actions)
    if not (0 <= start <= end < t):
        raise MarkRejected(f"mark steps {start}..{end} are outside the trajectory's {t} steps")
    if end - start + 1 > codec.l:
        raise MarkRejected(f"a mark covers at most l={codec.l} steps, got {end - start + 1}")
    key = codec.encode_segment(np.asarray(states)[start:end + 2], np.asarray(actions)[start:end + 1], rng)
    return AugmentedMark(augment(key, explanation, codec, p, rng, noise_std, rule_scope), explanation, key)


def augment_marks(marks: Sequence[tuple[Any, int, int, object]], codec: WindowCodec, p: int,
                  rng: np.random.Generator, noise_std: float = 0.001,
                  rule_scope: str = "marked") -> list[AugmentedMark]:
    """:func:`augment_mark` for each ``(trajectory, start, end, explanation)`` in order.

    Raises :class:`MarkRejected` with the ``index`` of the first mark that cannot be used (a rule that
    does not parse included), the other rejected marks in its ``others``; all marks are checked first.
    """
    out: list[AugmentedMark] = []
    rejected: list[MarkRejected] = []
    for n, (t, s, e, expl) in enumerate(marks):
        try:
            out.append(augment_mark(t.states, t.actions, int(s), int(e), expl, codec, p, rng, noise_std,
                                    rule_scope))
        except (MarkRejected, RuleError) as exc:
            reason = exc.reason if isinstance(exc, MarkRejected) else f"the rule does not parse: {exc}"
            rejected.append(MarkRejected(reason, n))
    if rejected:
        first = rejected[0]
        first.others = rejected[1:]
        raise first
    return out


def check_mark(states: np.ndarray, actions: np.ndarray, start: int, end: int, explanation: object,
               codec: WindowCodec, rng: np.random.Generator, rule_scope: str = "marked") -> None:
    """Raise :class:`MarkRejected` (or ``RuleError``) when :func:`augment_mark` could not use this mark.

    The same code with no copies made: the range and length, known features, a rule holding on the
    marked steps and, in rule scope ``"window"``, a padding of the window that makes it hold. The API
    runs it when a mark is sent, so that the worker does not meet the problem at the submit.
    """
    augment_mark(states, actions, start, end, explanation, codec, 0, rng, rule_scope=rule_scope)
