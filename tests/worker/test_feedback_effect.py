"""The change of λ·R_s on marked and unmarked steps that the worker stores after a refit."""
from __future__ import annotations

import math

import pytest

from iters_worker.feedback_effect import MarkedRange, iteration_effect, mark_effects


def test_mark_effects_sum_the_marked_steps_before_and_after():
    before = [[-0.1, -0.1, -0.1, -0.1], [0.0, 0.0]]
    after = [[-0.1, -0.5, -0.7, -0.1], [-0.2, -0.2]]
    out = mark_effects([MarkedRange(7, 0, 1, 2), MarkedRange(8, 1, 0, 0)], before, after)
    assert [e["mark_id"] for e in out] == [7, 8]
    assert out[0]["steps"] == 2
    assert out[0]["before"] == pytest.approx(-0.2) and out[0]["after"] == pytest.approx(-1.2)
    assert out[0]["change"] == pytest.approx(-1.0)
    assert out[1]["before"] == 0.0 and out[1]["after"] == pytest.approx(-0.2)


def test_no_rs_counts_as_zero_and_nan_is_skipped():
    out = mark_effects([MarkedRange(1, 0, 0, 1)], None, [[-1.0, float("nan")]])
    assert out[0]["before"] == 0.0 and out[0]["after"] == -1.0


def test_iteration_effect_splits_marked_and_unmarked_steps():
    env = [[1.0, 0.0, 0.0, 1.0], [0.5, float("nan")]]
    before = None
    after = [[0.0, -1.0, -1.0, 0.0], [-0.25, -0.25]]
    e = iteration_effect(env, [MarkedRange(1, 0, 1, 2)], before, after)
    assert e["marked_steps"] == 2 and e["unmarked_steps"] == 4
    assert e["marked_before"] == 0.0 and e["marked_after"] == pytest.approx(-1.0)
    assert e["unmarked_after"] == pytest.approx(-0.125)
    assert e["shaped_return_before"] == pytest.approx((2.0 + 0.5) / 2)
    assert e["shaped_return_after"] == pytest.approx((2.0 - 2.0 + 0.5 - 0.5) / 2)


def test_iteration_effect_without_marks_has_no_marked_mean():
    e = iteration_effect([[0.0, 0.0]], [], [[-0.1, -0.1]], [[-0.1, -0.3]])
    assert e["marked_steps"] == 0 and e["marked_before"] is None and e["marked_after"] is None
    assert math.isclose(e["unmarked_after"], -0.2)
