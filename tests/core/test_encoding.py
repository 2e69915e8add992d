"""Window encoding: layout, roundtrip, padding within bounds, suffix/trajectory windows, masks."""
from __future__ import annotations

import numpy as np
import pytest

from iters.core.encoding import (WindowCodec, decode, encode_segment, important_mask,
                                 window_size)
from iters.core.explanations import ActionExplanation, FeatureExplanation, RuleExplanation
from iters.core.spec import FeatureSpec, TaskSpec, Trajectory


def FakeTask() -> TaskSpec:
    """A real TaskSpec: x discrete 0..4, y continuous [-1, 1], v continuous [2, 3]; 3 actions."""
    return TaskSpec(
        name="fake", title="Fake", description="",
        features=(FeatureSpec("x", 0, 4, "discrete"), FeatureSpec("y", -1, 1, "continuous"),
                  FeatureSpec("v", 2, 3, "continuous")),
        actions=("a0", "a1", "a2"), make_env=lambda **kw: None, state_of=lambda o: o,
        metrics=lambda t: {}, defaults={})


@pytest.fixture
def codec() -> WindowCodec:
    return WindowCodec(FakeTask(), 4)


def make_traj(T: int, rng) -> Trajectory:
    states = np.stack([rng.integers(0, 5, T + 1), rng.uniform(-1, 1, T + 1), rng.uniform(2, 3, T + 1)], 1)
    return Trajectory(states.astype(np.float32), rng.integers(0, 3, T), np.zeros(T), np.zeros(T), np.zeros(T))


def test_window_sizes_match_design():
    assert window_size(5, 5) == 36 and window_size(7, 1) == 16 and window_size(5, 5) == 36


def assert_in_bounds(codec: WindowCodec, w: np.ndarray):
    s, a, _ = codec.decode(w)
    assert (s >= codec.lows).all() and (s <= codec.highs).all()
    disc = s[..., codec.discrete_mask]
    np.testing.assert_array_equal(disc, np.round(disc))
    assert ((a >= 0) & (a < codec.n_actions)).all()


def test_segment_roundtrip_and_padding(codec):
    rng = np.random.default_rng(0)
    tr = make_traj(3, rng)
    w = codec.encode_segment(tr.states, tr.actions, rng)
    assert w.shape == (codec.size,) and w.dtype == np.float32 and codec.size == 5 * 3 + 4 + 1
    s, a, L = codec.decode(w)
    assert L.tolist() == [3]
    np.testing.assert_array_equal(s[0, :4], tr.states)  # 3 states + final state
    np.testing.assert_array_equal(a[0, :3], tr.actions)
    assert_in_bounds(codec, w)
    # the raw layout: the final state is at row L, actions start after (l+1)*d
    np.testing.assert_array_equal(w[3 * 3:4 * 3], tr.states[3])
    np.testing.assert_array_equal(w[15:18], tr.actions)


def test_encode_batch_vectorised_matches_segments_and_padding_varies(codec):
    rng = np.random.default_rng(1)
    n = 2000
    lengths = rng.integers(1, 5, n)
    states = rng.uniform(0, 1, (n, 5, 3)).astype(np.float32)
    actions = rng.integers(0, 3, (n, 4))
    w = codec.encode_batch(states, actions, lengths, rng)
    s, a, L = codec.decode(w)
    np.testing.assert_array_equal(L, lengths)
    rows = np.arange(5)[None, :] <= lengths[:, None]
    np.testing.assert_array_equal(s[rows], states[rows])
    act_rows = np.arange(4)[None, :] < lengths[:, None]
    np.testing.assert_array_equal(a[act_rows], actions[act_rows])
    pad = s[~rows]
    assert (pad >= codec.lows).all() and (pad <= codec.highs).all()
    np.testing.assert_array_equal(pad[:, 0], np.round(pad[:, 0]))
    assert set(np.unique(pad[:, 0])) == {0, 1, 2, 3, 4}  # discrete padding covers [low, high]
    assert pad[:, 1].std() > 0.3  # continuous padding spread over [-1, 1]
    assert set(np.unique(a[~act_rows])) == {0, 1, 2}


def test_encode_errors(codec):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="needs 3 states"):
        codec.encode_segment(np.zeros((2, 3)), np.zeros(2), rng)
    with pytest.raises(ValueError, match="1..4"):
        codec.encode_segment(np.zeros((6, 3)), np.zeros(5), rng)
    with pytest.raises(ValueError, match="window size"):
        decode(np.zeros((1, 7)), 4, 3)


def test_free_function_matches_codec():
    t = FakeTask()
    w = encode_segment(np.full((2, 3), 2.0), np.array([1]), 4, t.lows, t.highs, t.discrete_mask, 3,
                       np.random.default_rng(0))
    assert w[-1] == 1 and (w[:6] == 2).all()


def test_trajectory_windows_are_all_segments(codec):
    rng = np.random.default_rng(2)
    tr = make_traj(6, rng)
    w = codec.trajectory_windows(tr, rng)
    assert w.shape == (6 + 5 + 4 + 3, codec.size)
    s, a, L = codec.decode(w)
    k = 0
    for length in range(1, 5):
        for start in range(0, 6 - length + 1):
            assert L[k] == length
            np.testing.assert_array_equal(s[k, :length + 1], tr.states[start:start + length + 1])
            np.testing.assert_array_equal(a[k, :length], tr.actions[start:start + length])
            k += 1
    assert codec.trajectory_windows(tr, rng, lengths=[4]).shape == (3, codec.size)
    assert codec.trajectory_windows(make_traj(0, rng), rng).shape == (0, codec.size)
    assert_in_bounds(codec, w)


def test_discrete_padding_with_fractional_bounds():
    rng = np.random.default_rng(4)
    from iters.core.encoding import random_states
    s = random_states((5000,), np.array([0.5]), np.array([3.5]), np.array([True]), rng)
    assert set(np.unique(s).tolist()) == {1.0, 2.0, 3.0}


def test_codec_rejects_infinite_bounds():
    t = FakeTask()
    object.__setattr__(t, "features", t.features[:2] + (FeatureSpec("v", 0, float("inf"), "continuous"),))
    with pytest.raises(ValueError, match=r"\['v'\] need finite bounds"):
        WindowCodec(t, 3)


def test_important_mask(codec):
    fi = codec.feature_index
    m = important_mask(FeatureExplanation(("y",)), 2, 4, 3, fi)
    assert np.flatnonzero(m).tolist() == [1, 4, 7, codec.size - 1]
    m = codec.important_mask(ActionExplanation(), 3)
    assert np.flatnonzero(m).tolist() == [15, 16, 17, codec.size - 1]
    assert np.flatnonzero(codec.important_mask(RuleExplanation("COUNT(x > 1) > 0"), 3)).tolist() == [codec.size - 1]
    with pytest.raises(ValueError, match="unknown feature 'z'"):
        codec.important_mask(FeatureExplanation(("z",)), 1)


def test_bounds_cover_every_window_element(codec):
    """Every element of real and padded windows lies within ``bounds()`` (what R_s input scaling uses)."""
    low, high = codec.bounds()
    assert low.shape == high.shape == (codec.size,)
    w = codec.random_windows(500, np.random.default_rng(0).integers(1, codec.l + 1, 500), np.random.default_rng(1))
    assert np.all(w >= low) and np.all(w <= high)
    assert high[-1] == codec.l and high[codec.actions_slice].max() == codec.n_actions - 1
