"""Feedback buffer B/M: Algorithm 1 counts on hand-built examples, growth, save/load, reference."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from iters.core.augment import augment, augment_mark
from iters.core.buffer import AugmentedMark, FeedbackBuffer
from iters.core.encoding import WindowCodec
from iters.core.explanations import ActionExplanation, FeatureExplanation, RuleExplanation
from iters.core.spec import FeatureSpec, TaskSpec

ROOT = Path(__file__).resolve().parents[2]


def make_codec(l=4) -> WindowCodec:
    task = TaskSpec(name="t", title="T", description="",
                    features=(FeatureSpec("x", 0, 4, "discrete"), FeatureSpec("y", -1, 1, "continuous")),
                    actions=("a0", "a1", "a2"), make_env=lambda **kw: None, state_of=lambda o: o,
                    metrics=lambda t: {}, defaults={})
    return WindowCodec(task, l)


def seg(codec, rng, actions, ys=None, xs=None):
    L = len(actions)
    ys = rng.uniform(-1, 1, L + 1) if ys is None else np.asarray(ys, dtype=float)
    xs = rng.integers(0, 5, L + 1) if xs is None else np.asarray(xs)
    return codec.encode_segment(np.stack([xs, ys], 1), np.asarray(actions), rng)


def mark(codec, key, expl, p, rng, noise_std=0.001):
    return AugmentedMark(augment(key, expl, codec, p, rng, noise_std), expl, key)


def test_algorithm1_counts_hand_built():
    codec = make_codec()
    rng = np.random.default_rng(0)
    turns = seg(codec, rng, [1, 1, 1, 1])
    other = seg(codec, rng, [0, 1, 0, 2])
    b0 = np.stack([
        seg(codec, rng, [1, 1, 1, 1]),  # 0: same actions as the mark -> similar
        seg(codec, rng, [1, 1, 1]),  # 1: same actions but L = 3 -> not similar
        seg(codec, rng, [0, 1, 0, 2]),  # 2: matches the second mark of iteration 2
        seg(codec, rng, [2, 2, 2, 2]),  # 3: never similar
    ])
    buf = FeedbackBuffer(codec)
    buf.add_initial(b0)
    assert buf.counts.tolist() == [0, 0, 0, 0]
    act = ActionExplanation()

    # iteration 1: the 4-turn mark matches B0 entry 0 (M=0) -> M_A = 1; entry 0 -> 1
    st = buf.add_iteration([mark(codec, turns, act, 3, rng)])
    assert st["mark_counts"] == [1.0] and st["matched"] == 1 and st["new"] == 3
    assert buf.counts.tolist() == [1, 0, 0, 0, 1, 1, 1]

    # iteration 2: repeated mark -> M_A = 1 + max(1, 1) = 2, all its earlier copies +1;
    # a new mark matching only B0 entry 2 (M=0) starts at 1
    st = buf.add_iteration([mark(codec, seg(codec, rng, [1, 1, 1, 1]), act, 2, rng),
                            mark(codec, other, act, 2, rng)])
    assert st["mark_counts"] == [2.0, 1.0] and st["matched"] == 5
    assert buf.counts.tolist() == [2, 0, 1, 0, 2, 2, 2, 2, 2, 1, 1]

    # iteration 3: a brand-new pattern matches nothing -> 1; nothing else changes
    st = buf.add_iteration([mark(codec, seg(codec, rng, [2, 0, 2]), act, 2, rng)])
    assert st["mark_counts"] == [1.0] and st["matched"] == 0
    assert buf.counts.tolist() == [2, 0, 1, 0, 2, 2, 2, 2, 2, 1, 1, 1, 1]
    assert len(buf) == 13 and buf.windows.shape == (13, codec.size)


def test_two_marks_same_iteration_increment_entry_once():
    codec = make_codec()
    rng = np.random.default_rng(1)
    buf = FeedbackBuffer(codec)
    buf.add_initial(np.stack([seg(codec, rng, [1, 1])]))
    k1, k2 = seg(codec, rng, [1, 1]), seg(codec, rng, [1, 1])
    buf.add_iteration([mark(codec, k1, ActionExplanation(), 1, rng)])
    st = buf.add_iteration([mark(codec, k1, ActionExplanation(), 1, rng), mark(codec, k2, ActionExplanation(), 1, rng)])
    assert st["mark_counts"] == [2.0, 2.0]
    assert buf.counts.tolist() == [2, 2, 2, 2]


def test_feature_similarity_uses_tolerance_on_continuous_and_ignores_other_elements():
    codec = make_codec()
    rng = np.random.default_rng(2)
    ys = [0.5, 0.25, 0.0, -0.25]
    key = seg(codec, rng, [0, 1, 2], ys=ys)
    expl = FeatureExplanation(("y",))
    near = seg(codec, rng, [2, 2, 2], ys=np.add(ys, 0.009))  # other actions/x, y within 0.01
    far = seg(codec, rng, [0, 1, 2], ys=np.add(ys, [0, 0, 0.02, 0]))  # one y off by 0.02
    buf = FeedbackBuffer(codec)
    buf.add_initial(np.stack([near, far]))
    assert buf.similar(key, expl).tolist() == [True, False]
    # a repeated noisy mark finds its own augmented copies (noise 0.001 << tol 0.01)
    buf.add_iteration([mark(codec, key, expl, 200, rng)])
    st = buf.add_iteration([mark(codec, key, expl, 10, rng)])
    assert st["mark_counts"] == [2.0] and st["matched"] == 201
    assert FeedbackBuffer(codec, rtol=0.02).similar(key, expl, upto=0).shape == (0,)


def test_rule_similarity_evaluates_rule_on_entries():
    codec = make_codec()
    rng = np.random.default_rng(3)
    expl = RuleExplanation("COUNT(action > 0) > 2")
    buf = FeedbackBuffer(codec)
    buf.add_initial(np.stack([seg(codec, rng, [1, 2, 1, 0]), seg(codec, rng, [0, 2, 0, 1]),
                              seg(codec, rng, [1, 2, 1])]))
    key = seg(codec, rng, [2, 2, 2, 2])
    st = buf.add_iteration([mark(codec, key, expl, 5, rng)])
    assert st["mark_counts"] == [1.0] and buf.counts[:3].tolist() == [1, 0, 0]  # L=3 entry differs
    st = buf.add_iteration([mark(codec, key, expl, 5, rng)])
    assert st["mark_counts"] == [2.0] and st["matched"] == 6


def test_growth_save_load_roundtrip(tmp_path):
    codec = make_codec()
    rng = np.random.default_rng(4)
    buf = FeedbackBuffer(codec, capacity=2)
    w = codec.random_windows(3000, rng.integers(1, 5, 3000), rng)
    buf.add_initial(w[:1000])
    buf.add_initial(w[1000:])
    buf.add_iteration([mark(codec, w[0].copy(), ActionExplanation(), 7, rng)])
    np.testing.assert_array_equal(buf.windows[:3000], w)
    path = tmp_path / "sub" / "buffer.npz"
    buf.save(path)
    buf.save(path)  # overwrite atomically
    assert sorted(p.name for p in path.parent.iterdir()) == ["buffer.npz"]
    loaded = FeedbackBuffer.load(path, codec)
    np.testing.assert_array_equal(loaded.windows, buf.windows)
    np.testing.assert_array_equal(loaded.counts, buf.counts)
    assert loaded.rtol == buf.rtol
    with pytest.raises(ValueError, match="l=4"):
        FeedbackBuffer.load(path, make_codec(l=3))
    with pytest.raises(ValueError, match="shape"):
        buf.add_initial(np.zeros((2, 5)))


def test_vectorised_update_is_fast_at_1e6_windows():
    import time

    codec = make_codec(5)
    rng = np.random.default_rng(5)
    buf = FeedbackBuffer(codec, capacity=1_000_010)
    buf.add_initial(codec.random_windows(1_000_000, rng.integers(1, 6, 1_000_000), rng))
    key = seg(codec, rng, [1, 1, 1, 1])
    t0 = time.perf_counter()
    st = buf.add_iteration([mark(codec, key, ActionExplanation(), 10, rng),
                            mark(codec, seg(codec, rng, [0, 0, 2, 1, 1]), FeatureExplanation(("y",)), 10, rng)])
    dt = time.perf_counter() - t0
    assert st["matched"] > 0 and len(buf) == 1_000_020
    assert dt < 5.0, f"one iteration at 10^6 windows took {dt:.2f}s"


def load_reference():
    spec = importlib.util.spec_from_file_location("reference_algorithm1", ROOT / "bench" / "reference_algorithm1.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_reference_per_element_algorithm1_gives_same_counts():
    ref = load_reference()
    codec = make_codec()
    rng = np.random.default_rng(6)
    # small discrete-valued buffer so that matches happen: actions/x from few values, L in 1..4
    init = codec.random_windows(300, rng.integers(2, 4, 300), rng)
    init[:, codec.actions_slice] = rng.integers(0, 2, (300, codec.l))
    buf = FeedbackBuffer(codec)
    buf.add_initial(init)
    B, M = init.tolist(), [0.0] * 300
    expls = [ActionExplanation(), FeatureExplanation(("x",)), RuleExplanation("COUNT(action > 0) >= 2")]
    for it in range(3):
        marks = []
        for e in expls:
            key = init[rng.integers(0, 300)].copy() if it < 2 else seg(codec, rng, [1, 1, 0])
            if isinstance(e, RuleExplanation) and not (key[codec.actions_slice][:int(key[-1])] > 0).sum() >= 2:
                key = seg(codec, rng, [1, 1, 0])
            marks.append(AugmentedMark(augment(key, e, codec, 6, rng, noise_std=0.0), e, key))
        buf.add_iteration(marks)
        B, M = ref.reference_iteration(B, M, marks, codec)
        np.testing.assert_array_equal(buf.counts, np.asarray(M, dtype=np.float32))
        np.testing.assert_array_equal(buf.windows, np.asarray(B, dtype=np.float32))
    assert buf.counts.max() >= 2  # the example exercises repeated marks


def test_augment_mark_then_buffer():
    codec = make_codec()
    rng = np.random.default_rng(7)
    states = np.stack([np.arange(7) % 5, np.linspace(-1, 1, 7)], 1)
    actions = np.array([1, 1, 1, 1, 0, 0])
    buf = FeedbackBuffer(codec)
    am = augment_mark(states, actions, 0, 3, ActionExplanation(), codec, 20, rng)
    assert buf.add_iteration([am]) == {"matched": 0, "new": 20, "mark_counts": [1.0], "matched_per_mark": [0],
                                       "size": 20}


def test_last_changed_lists_the_appended_and_recounted_rows():
    """What an incremental R_s refit trains on: rows whose M the call incremented, then the new ones."""
    codec = make_codec()
    rng = np.random.default_rng(3)
    expl = RuleExplanation("COUNT(action > 0) > 2")
    buf = FeedbackBuffer(codec)
    buf.add_initial(np.stack([seg(codec, rng, [1, 2, 1, 0]), seg(codec, rng, [0, 2, 0, 1])]))
    key = seg(codec, rng, [2, 2, 2, 2])
    before = buf.counts.copy()
    buf.add_iteration([mark(codec, key, expl, 3, rng)])
    recounted = np.flatnonzero(buf.counts[:2] != before)
    assert buf.last_changed.tolist() == [*recounted.tolist(), 2, 3, 4] and recounted.tolist() == [0]


def test_rule_scope_window_matches_entries_of_every_length(tmp_path):
    """Scope "window": an entry of any L matches a rule mark when the rule holds over all l slots; scope
    "marked": only entries of the mark's L whose first L steps satisfy it. The scope survives save/load."""
    codec = WindowCodec(TaskSpec(name="t", title="T", description="", features=(FeatureSpec("x", 0, 4, "discrete"),),
                                 actions=("a0", "a1"), make_env=lambda **kw: None, state_of=lambda o: o,
                                 metrics=lambda t: {}, defaults={}), 3)
    rng = np.random.default_rng(9)
    expl = RuleExplanation("COUNT(action == 1) >= 3")
    a0 = (codec.l + 1) * codec.d

    def entry(L, actions):
        w = codec.encode_segment(np.zeros((L + 1, 1)), np.asarray(actions[:L]), rng)
        w[a0:a0 + codec.l] = actions  # fix the padding too
        return w

    stored = np.stack([entry(1, [1, 1, 1]), entry(1, [1, 0, 1]), entry(3, [1, 1, 1]), entry(2, [1, 1, 0])])
    key = entry(3, [1, 1, 1])
    by_scope = {}
    for scope in ("marked", "window"):
        buf = FeedbackBuffer(codec, rule_scope=scope)
        buf.add_initial(stored)
        by_scope[scope] = buf.similar(key, expl).tolist()
        stats = buf.add_iteration([AugmentedMark(key[None], expl, key)])
        assert stats["mark_counts"] == [1.0] and stats["matched"] == sum(by_scope[scope])
        buf.save(tmp_path / f"{scope}.npz")
        assert FeedbackBuffer.load(tmp_path / f"{scope}.npz", codec).rule_scope == scope
    assert by_scope == {"marked": [False, False, True, False], "window": [True, False, True, False]}
    with pytest.raises(ValueError, match="rule_scope"):
        FeedbackBuffer(codec, rule_scope="all")
