"""Straightforward per-element implementation of the paper's Algorithm 1 (one iteration).

For the speed comparison with the vectorised :class:`iters.core.buffer.FeedbackBuffer` and as an
executable reading of the paper: plain Python loops over every augmented window t in D_A and every
entry of B, comparing important elements one by one (same similarity as the buffer's docstring).

    python bench/reference_algorithm1.py            # times both on a small buffer
"""
from __future__ import annotations

import time

import numpy as np

from iters.core.augment import windows_satisfy
from iters.core.buffer import DEFAULT_RTOL, AugmentedMark
from iters.core.encoding import WindowCodec
from iters.core.explanations import RuleExplanation
from iters.core.rules import parse_rule


def _similar(b: list[float], t: list[float], explanation: object, codec: WindowCodec, rtol: float) -> bool:
    """Is buffer entry b similar to window t, comparing t's important elements only?"""
    L = int(round(t[-1]))
    if int(round(b[-1])) != L:
        return False
    if isinstance(explanation, RuleExplanation):
        rule = parse_rule(explanation.rule, codec.feature_names)
        return bool(windows_satisfy(rule, np.asarray([b], dtype=np.float32), codec)[0])
    mask = codec.important_mask(explanation, L)
    n_state = (codec.l + 1) * codec.d
    for i in range(len(t)):
        if not mask[i]:
            continue
        if i < n_state and not codec.discrete_mask[i % codec.d]:
            f = i % codec.d
            if abs(b[i] - t[i]) > rtol * float(codec.highs[f] - codec.lows[f]):
                return False
        elif abs(b[i] - t[i]) > 0.25:
            return False
    return True


def reference_iteration(B: list[list[float]], M: list[float], marks: list[AugmentedMark],
                        codec: WindowCodec, rtol: float = DEFAULT_RTOL) -> tuple[list[list[float]], list[float]]:
    """Algorithm 1, one iteration: returns (B⁽ⁱ⁾, M⁽ⁱ⁾) as new lists."""
    old_b, old_m = B, list(M)
    d_a: list[tuple[list[float], object]] = [(list(map(float, t)), mk.explanation) for mk in marks
                                             for t in mk.windows]
    m_a = []
    for t, expl in d_a:  # findIndex(B⁽ⁱ⁻¹⁾, t): the most-marked match
        best = 0.0
        for j, b in enumerate(old_b):
            if _similar(b, t, expl, codec, rtol):
                best = max(best, old_m[j])
        m_a.append(best + 1.0)
    new_m = list(old_m)
    for j, b in enumerate(old_b):  # similar(t, D_A): +1 once
        if any(_similar(b, t, expl, codec, rtol) for t, expl in d_a):
            new_m[j] += 1.0
    return old_b + [t for t, _ in d_a], new_m + m_a


def main() -> None:  # pragma: no cover - manual benchmark
    from iters.core.augment import augment
    from iters.core.buffer import FeedbackBuffer
    from iters.core.explanations import ActionExplanation
    from iters.core.spec import FeatureSpec, TaskSpec

    task = TaskSpec(name="bench", title="", description="",
                    features=tuple(FeatureSpec(f"f{i}", 0, 4, "discrete") for i in range(5)),
                    actions=("forward", "turn"), make_env=lambda **k: None, state_of=lambda o: o,
                    metrics=lambda t: {}, defaults={})
    codec = WindowCodec(task, 5)
    rng = np.random.default_rng(0)
    for n_b, p in [(1000, 50), (2000, 100)]:
        init = codec.random_windows(n_b, rng.integers(1, 6, n_b), rng)
        key = init[0].copy()
        marks = [AugmentedMark(augment(key, ActionExplanation(), codec, p, rng), ActionExplanation(), key)]
        t0 = time.perf_counter()
        reference_iteration(init.tolist(), [0.0] * n_b, marks, codec)
        t_ref = time.perf_counter() - t0
        buf = FeedbackBuffer(codec)
        buf.add_initial(init)
        t0 = time.perf_counter()
        buf.add_iteration(marks)
        t_vec = time.perf_counter() - t0
        print(f"|B|={n_b} p={p}: reference {t_ref:.3f}s, vectorised {t_vec * 1e3:.2f} ms, x{t_ref / t_vec:.0f}")


if __name__ == "__main__":  # pragma: no cover
    main()
