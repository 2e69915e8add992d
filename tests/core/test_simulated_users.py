"""The paper's simulated users on hand-built trajectories."""
from __future__ import annotations

import numpy as np
import pytest

from iters.core.envs import get_task
from iters.core.explanations import ActionExplanation, FeatureExplanation, RuleExplanation
from iters.core.rules import parse_rule
from iters.core.simulated_users import gridworld_user, highway_user, inventory_user, inventory_user_summary
from iters.core.spec import MarkSpec, Trajectory


def traj(states, actions) -> Trajectory:
    s = np.asarray(states, np.float32)
    a = np.asarray(actions, np.int64)
    z = np.zeros(a.shape[0])
    return Trajectory(s, a, z, z, z)


def grid(actions, goal_at_end=False) -> Trajectory:
    T = len(actions)
    s = np.tile(np.array([0, 0, 3, 3, 0], np.float32), (T + 1, 1))
    if goal_at_end:
        s[-1, :2] = 3
    return traj(s, actions)


def test_tasks_wire_their_users():
    assert get_task("gridworld").simulated_user is gridworld_user
    assert get_task("inventory").simulated_user is inventory_user
    assert get_task("highway").simulated_user is highway_user
    assert get_task("cartpole").simulated_user is None


def test_gridworld_marks_one_four_turn_window_of_best_ranked():
    trajs = [grid([0, 1, 1, 1, 0, 1]), grid([0, 0, 1, 1, 1, 1, 1]), grid([1, 1, 1, 1])]
    marks = gridworld_user(trajs, 5)
    assert marks == [MarkSpec(1, 2, 5, ActionExplanation())]
    assert marks[0].end_step - marks[0].start_step + 1 == 4


def test_gridworld_no_marks_when_a_trajectory_reaches_the_goal():
    trajs = [grid([1, 1, 1, 1]), grid([0, 0, 0], goal_at_end=True)]
    assert gridworld_user(trajs, 5) == []


def test_gridworld_no_marks_without_four_turns():
    assert gridworld_user([grid([1, 1, 1, 0, 1, 1, 1])], 5) == []


def test_gridworld_user_needs_l_of_four():
    with pytest.raises(ValueError, match="l=3"):
        gridworld_user([grid([1, 1, 1, 1])], 3)


def inv(actions) -> Trajectory:
    return traj(np.zeros((len(actions) + 1, 1)), actions)


OK_WEEKS = [1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0]  # never > 5 orders in 7 days
BAD_WEEKS = [0, 0, 1, 2, 0, 3, 1, 1, 4, 0, 0, 0, 0, 0]  # days 2..8: 6 orders


def test_inventory_marks_first_week_with_more_than_five_orders_of_the_best_ranked():
    marks = inventory_user([inv(BAD_WEEKS), inv([1] * 14)], 7)
    assert marks == [MarkSpec(0, 2, 8, RuleExplanation("COUNT(action > 0) > 5"))]


def test_inventory_default_user_looks_at_the_best_ranked_trajectory_only():
    # the reference implementation's user: later summary trajectories are never checked
    assert inventory_user([inv(OK_WEEKS), inv(BAD_WEEKS), inv([1] * 14)], 7) == []


def test_inventory_summary_user_looks_through_all_trajectories():
    marks = inventory_user_summary([inv(OK_WEEKS), inv(BAD_WEEKS), inv([1] * 14)], 7)
    assert marks == [MarkSpec(1, 2, 8, RuleExplanation("COUNT(action > 0) > 5"))]
    assert inventory_user([inv(OK_WEEKS), inv(BAD_WEEKS)], 7, inspect="summary") == marks
    with pytest.raises(ValueError, match="inspect"):
        inventory_user([inv(OK_WEEKS)], 7, inspect="first")


def test_task_user_variants_by_name():
    task = get_task("inventory")
    assert task.user() is inventory_user and task.user("default") is inventory_user
    assert task.user("summary") is inventory_user_summary
    with pytest.raises(ValueError, match="choices: default, summary"):
        task.user("strict")
    with pytest.raises(ValueError, match="no simulated user 'default'.*choices: none"):
        get_task("cartpole").user()


def test_inventory_exactly_five_orders_is_fine():
    assert inventory_user([inv([1, 1, 1, 1, 1, 0, 0] * 2)], 7) == []


def test_inventory_rule_parses_for_the_task_and_holds_on_the_week_it_marks():
    task = get_task("inventory")
    d = len(task.features)
    t = traj(np.zeros((len(BAD_WEEKS) + 1, d)), BAD_WEEKS)
    (mark,) = inventory_user([t], 7)
    rule = parse_rule(mark.explanation.rule, [f.name for f in task.features], task.actions)
    s, e = mark.start_step, mark.end_step
    week = t.actions[s:e + 1][None]
    assert rule.evaluate(t.states[s:e + 1][None], week, np.array([7]))[0]
    # the rule is the mark's reason: one order fewer in that week and it no longer holds
    fewer = week.copy()
    fewer[0, np.flatnonzero(fewer[0])[0]] = 0
    assert not rule.evaluate(t.states[s:e + 1][None], fewer, np.array([7]))[0]


def hw(ys) -> Trajectory:
    s = np.zeros((len(ys), 5), np.float32)
    s[:, 0], s[:, 2] = 1.0, ys
    return traj(s, np.ones(len(ys) - 1))


def test_highway_marks_every_window_with_three_lane_changes_greedily():
    # changes at steps 1, 2, 3 (→ first full window 0..4), then 8, 9, 11 (→ 7..11); 0.02 jitter ignored
    ys = [0.5, 0.5, 0.75, 0.5, 0.25, 0.25, 0.27, 0.25, 0.25, 0.5, 0.75, 0.75, 0.5, 0.5, 0.5]
    quiet = hw([0.25] * 10)
    marks = highway_user([quiet, hw(ys)], 5)
    assert marks == [MarkSpec(1, 0, 4, FeatureExplanation(("y",))), MarkSpec(1, 7, 11, FeatureExplanation(("y",)))]


def test_highway_marks_are_non_overlapping():
    ys = np.array([0.0, 0.25] * 8)  # a change at every step
    marks = highway_user([hw(ys)], 5)
    assert [(m.start_step, m.end_step) for m in marks] == [(0, 4), (5, 9), (10, 14)]


def test_highway_two_changes_not_marked():
    assert highway_user([hw([0, .25, .25, .5, .5, .5, .5])], 5) == []


# ---------------------------------------------------------------- properties
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from iters.core.metrics import trailing_count, window_counts  # noqa: E402

flags_st = st.lists(st.booleans(), min_size=0, max_size=40)


@settings(max_examples=60, deadline=None)
@given(flags_st, st.integers(1, 8))
def test_trailing_and_window_counts_match_loops(flags, w):
    f = np.array(flags, dtype=bool)
    assert trailing_count(f, w).tolist() == [int(f[max(0, t - w + 1): t + 1].sum()) for t in range(len(f))]
    expected = [int(f[s: s + w].sum()) for s in range(len(f) - w + 1)] if len(f) > w else [int(f.sum())]
    assert window_counts(f, w).tolist() == expected


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.sampled_from([0.0, 0.25, 0.5, 0.75]), min_size=1, max_size=30), min_size=1, max_size=4))
def test_highway_marks_valid_and_maximal(ys_list):
    trajs = [hw(ys) for ys in ys_list]
    marks = highway_user(trajs, 5)
    for i, t in enumerate(trajs):
        changes = np.abs(np.diff(t.states[:, 2])) > 0.1
        mine = sorted((m.start_step, m.end_step) for m in marks if m.trajectory == i)
        for (s, e), nxt in zip(mine, mine[1:] + [(10**9, None)]):
            assert e - s + 1 == min(5, t.length) and e < nxt[0]  # ≤ l steps, non-overlapping
            assert changes[s: e + 1].sum() >= 3
        covered = np.zeros(t.length, bool)
        for s, e in mine:
            covered[s: e + 1] = True
        for s in range(max(t.length - 4, 0)):  # any unmarked full window has < 3 changes
            if not covered[s: s + 5].any():
                assert changes[s: s + 5].sum() < 3


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.integers(0, 4), min_size=7, max_size=15), min_size=1, max_size=5))
def test_inventory_mark_is_first_offending_week(action_lists):
    trajs = [inv(a) for a in action_lists]
    offending = [(i, s) for i, a in enumerate(action_lists) for s in range(len(a) - 6)
                 if sum(x > 0 for x in a[s: s + 7]) > 5]
    for user, seen in ((inventory_user_summary, offending), (inventory_user, [o for o in offending if o[0] == 0])):
        marks = user(trajs, 7)
        if not seen:
            assert marks == []
        else:
            i, s = seen[0]
            assert [(m.trajectory, m.start_step, m.end_step) for m in marks] == [(i, s, s + 6)]
