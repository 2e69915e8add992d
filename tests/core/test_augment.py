"""Augmentation A(T): important elements and L kept, the rest random in bounds; rule marks satisfy."""
from __future__ import annotations

import numpy as np
import pytest

from iters.core.augment import augment, augment_mark, constructive_samples, windows_satisfy
from iters.core.encoding import WindowCodec
from iters.core.explanations import ActionExplanation, FeatureExplanation, RuleExplanation
from iters.core.rules import RuleError, parse_rule
from iters.core.spec import FeatureSpec, TaskSpec


def make_task(features, n_actions) -> TaskSpec:
    return TaskSpec(name="t", title="T", description="", features=tuple(features),
                    actions=tuple(f"a{i}" for i in range(n_actions)), make_env=lambda **kw: None,
                    state_of=lambda o: o, metrics=lambda t: {}, defaults={})


@pytest.fixture
def codec() -> WindowCodec:
    return WindowCodec(make_task([FeatureSpec("x", 0, 4, "discrete"), FeatureSpec("y", -1, 1, "continuous"),
                                  FeatureSpec("v", 0, 30, "continuous")], 5), 5)


def marked(codec, rng, L=4):
    states = np.stack([rng.integers(0, 5, L + 1), rng.uniform(-1, 1, L + 1), rng.uniform(0, 30, L + 1)], 1)
    return codec.encode_segment(states, rng.integers(0, 5, L), rng)


def assert_in_bounds(codec, w, slack=0.0):
    s, a, _ = codec.decode(w)
    assert (s >= codec.lows - slack).all() and (s <= codec.highs + slack).all()
    disc = s[..., codec.discrete_mask]
    np.testing.assert_array_equal(disc, np.round(disc))
    assert ((a >= 0) & (a < codec.n_actions)).all()


@pytest.mark.parametrize("expl", [FeatureExplanation(("y",)), FeatureExplanation(("x", "v")), ActionExplanation()])
def test_keeps_important_elements_and_length(codec, expl):
    rng = np.random.default_rng(0)
    w = marked(codec, rng)
    out = augment(w, expl, codec, 5000, rng, noise_std=0.001)
    assert out.shape == (5000, codec.size) and out.dtype == np.float32
    mask = codec.important_mask(expl, 4)
    cont = mask & codec.continuous
    disc = mask & ~codec.continuous
    np.testing.assert_array_equal(out[:, disc], np.broadcast_to(w[disc], (5000, disc.sum())))
    assert (out[:, -1] == 4).all()
    if cont.any():
        dev = out[:, cont] - w[cont]
        assert np.abs(dev).max() < 0.01 and 0.0007 < dev.std() < 0.0013  # N(0, 0.001)
    free = ~mask
    # everything else is randomised: spread over the bounds, not copies of the mark
    assert (out[:, free] != w[free]).mean() > 0.7
    assert_in_bounds(codec, out[:, :], slack=0.01)


def test_noise_zero_is_exact_copy_of_important(codec):
    rng = np.random.default_rng(1)
    w = marked(codec, rng, L=2)
    out = augment(w, FeatureExplanation(("y",)), codec, 100, rng, noise_std=0.0)
    m = codec.important_mask(FeatureExplanation(("y",)), 2)
    np.testing.assert_array_equal(out[:, m], np.broadcast_to(w[m], (100, m.sum())))
    assert_in_bounds(codec, out)


def inventory_codec(l=7):
    return WindowCodec(make_task([FeatureSpec("stock", 0, 50, "discrete")], 5), l)


def test_rule_augmentation_satisfies_rule_and_keeps_length():
    codec = inventory_codec()
    rng = np.random.default_rng(2)
    key = codec.encode_segment(np.full((8, 1), 10.0), np.array([1, 2, 1, 3, 4, 1, 0]), rng)
    expl = RuleExplanation("COUNT(action > 0) > 5")
    out = augment(key, expl, codec, 3000, rng)
    rule = parse_rule(expl.rule, codec.feature_names)
    assert out.shape == (3000, codec.size)
    assert windows_satisfy(rule, out, codec).all()
    assert (out[:, -1] == 7).all()
    assert_in_bounds(codec, out)
    assert len({tuple(r) for r in out[:, :-1]}) > 2900  # diverse, not copies


def test_rule_augmentation_rare_rule_uses_constructive_fallback():
    codec = WindowCodec(make_task([FeatureSpec("y", -1, 1, "continuous"), FeatureSpec("x", 0, 9, "discrete")], 5), 5)
    rng = np.random.default_rng(3)
    states = np.array([[0.91, 3], [0.95, 3], [0.99, 3], [0.97, 3], [0.96, 3], [0.0, 0]])
    key = codec.encode_segment(states, np.array([4, 4, 4, 4, 4]), rng)
    text = "MIN(y) > 0.9 AND COUNT(action == 4) >= 5 AND MAX(x) == 3"  # ~1e-9 acceptance
    out = augment(key, RuleExplanation(text), codec, 500, rng)
    assert out.shape == (500, codec.size)
    assert windows_satisfy(parse_rule(text, codec.feature_names), out, codec).all()
    assert (out[:, -1] == 5).all()
    assert np.unique(out[:, 0]).size > 100  # y re-randomised within the rule's slack
    assert_in_bounds(codec, out)


def test_constructive_invariant_with_prev():
    codec = WindowCodec(make_task([FeatureSpec("lane", 0, 3, "discrete")], 3), 5)
    rng = np.random.default_rng(4)
    key = codec.encode_segment(np.array([[0], [1], [2], [1], [0], [0]]), np.array([0, 1, 2, 0, 1]), rng)
    rule = parse_rule("COUNT(lane != prev(lane)) >= 4", codec.feature_names)
    out = constructive_samples(key, rule, codec, 5, 400, rng)
    assert windows_satisfy(rule, out, codec).all()
    assert np.unique(out[:, :5], axis=0).shape[0] > 10


def test_rule_must_hold_on_mark_and_parse():
    codec = inventory_codec()
    rng = np.random.default_rng(5)
    key = codec.encode_segment(np.full((8, 1), 10.0), np.zeros(7, dtype=int), rng)
    with pytest.raises(ValueError, match="do not satisfy"):
        augment(key, RuleExplanation("COUNT(action > 0) > 5"), codec, 10, rng)
    with pytest.raises(RuleError, match="did you mean 'stock'"):
        augment(key, RuleExplanation("MAX(stok) > 5"), codec, 10, rng)


def test_augment_mark_encodes_step_range(codec):
    rng = np.random.default_rng(6)
    states = rng.uniform(0, 1, (11, 3)).astype(np.float32)
    states[:, 0] = np.arange(11) % 5
    actions = rng.integers(0, 5, 10)
    am = augment_mark(states, actions, 2, 5, ActionExplanation(), codec, 50, rng)
    s, a, L = codec.decode(am.key_window)
    assert L[0] == 4 and (a[0, :4] == actions[2:6]).all() and (s[0, :5] == states[2:7]).all()
    assert (am.windows[:, codec.actions_slice][:, :4] == actions[2:6]).all()
    with pytest.raises(ValueError, match="at most l=5"):
        augment_mark(states, actions, 0, 5, ActionExplanation(), codec, 5, rng)
    with pytest.raises(ValueError, match="outside"):
        augment_mark(states, actions, 8, 10, ActionExplanation(), codec, 5, rng)


def test_rule_scope_window_reads_the_padding_too():
    """Scope "window" evaluates the rule over all l slots; "marked" over the first L steps only."""
    codec = inventory_codec()
    rng = np.random.default_rng(6)
    rule = parse_rule("COUNT(action > 0) > 5", codec.feature_names)
    w = codec.encode_segment(np.full((3, 1), 10.0), np.array([1, 1]), rng)  # L = 2: cannot hold on 2 steps
    w[(codec.l + 1) * codec.d + 2:-1] = 1  # padding: five more orders
    assert not windows_satisfy(rule, w[None], codec)[0]
    assert windows_satisfy(rule, w[None], codec, "window")[0]
    w[(codec.l + 1) * codec.d + 2:-1] = 0
    assert not windows_satisfy(rule, w[None], codec, "window")[0]
    with pytest.raises(ValueError, match="rule scope"):
        windows_satisfy(rule, w[None], codec, "steps")


@pytest.mark.parametrize("L, text", [(7, "COUNT(action > 0) > 5"), (3, "COUNT(action > 0) >= 3"),
                                     (3, "MIN(stock) >= 45 AND COUNT(action == 4) >= 3")])
def test_rule_augmentation_in_window_scope_satisfies_over_all_slots(L, text):
    """Window-scope copies satisfy the rule over all l slots and keep L (the last case needs the padding
    of the marked steps re-drawn first, and the constructive fallback: acceptance ≈ (6/51)^7)."""
    codec = inventory_codec()
    rng = np.random.default_rng(7)
    key = codec.encode_segment(np.full((L + 1, 1), 48.0), np.full(L, 4), rng)
    out = augment(key, RuleExplanation(text), codec, 2000, rng, rule_scope="window")
    rule = parse_rule(text, codec.feature_names)
    assert out.shape == (2000, codec.size)
    assert windows_satisfy(rule, out, codec, "window").all()
    assert (out[:, -1] == L).all()
    assert_in_bounds(codec, out)


def test_rule_augmentation_in_window_scope_refuses_an_impossible_window():
    """A rule that holds on the marked steps but can hold on no full window is a clear error."""
    codec = inventory_codec()
    rng = np.random.default_rng(8)
    key = codec.encode_segment(np.full((3, 1), 10.0), np.array([1, 1]), rng)
    with pytest.raises(ValueError, match="whole 7-step window"):
        augment(key, RuleExplanation("COUNT(action > 0) <= 2 AND COUNT(action == 0) == 0"), codec, 10, rng,
                rule_scope="window")


def test_unusable_marks_raise_mark_rejected_with_their_index(codec):
    """The person's input is told apart from a fault by type: MarkRejected (a ValueError) with the
    position of each unusable mark; a rule that does not parse is one too."""
    from iters.core.augment import MarkRejected, augment_marks
    from iters.core.spec import Trajectory

    rng = np.random.default_rng(7)
    states = rng.uniform(0, 1, (11, 3)).astype(np.float32)
    states[:, 0] = np.arange(11) % 5
    actions = np.zeros(10, dtype=int)
    traj = Trajectory(states, actions, np.zeros(10), None, np.zeros(10))
    good = (traj, 0, 3, ActionExplanation())
    marks = [good, (traj, 0, 3, RuleExplanation("COUNT(action > 0) > 2")), good,
             (traj, 8, 12, ActionExplanation()), (traj, 0, 2, RuleExplanation("MAX(xx) > 1")),
             (traj, 0, 2, FeatureExplanation(("nope",)))]
    with pytest.raises(MarkRejected) as e:
        augment_marks(marks, codec, 20, rng)
    got = [(r.index, r.reason) for r in [e.value, *e.value.others]]
    assert [i for i, _ in got] == [1, 3, 4, 5]
    assert "do not satisfy" in got[0][1] and "outside" in got[1][1]
    assert "does not parse" in got[2][1] and "unknown feature" in got[3][1]
    assert str(e.value).startswith("mark 1: ")
    out = augment_marks([good, good], codec, 20, rng)
    assert len(out) == 2 and out[0].windows.shape == (20, codec.size)
    with pytest.raises(MarkRejected, match="outside"):  # a single mark: no index
        augment_mark(states, actions, 8, 10, ActionExplanation(), codec, 5, rng)
