"""describe_rule: one plain sentence per rule, over every AST node kind and each environment's actions."""
from __future__ import annotations

import numpy as np
import pytest

from iters.core.envs.registry import BUILTIN_TASKS, get_task
from iters.core.rules import parse_rule
from iters.core.rules import ast as A
from iters.core.rules.describe import describe_rule
from iters.core.rules.parser import MAX_RULE_DEPTH

GRID = ("forward", "turn")
HIGHWAY = ("lane_left", "idle", "lane_right", "faster", "slower")
FIELDS = ("x", "y", "speed")


def body(text: str, actions: tuple[str, ...] = GRID, window: int | None = 5, fields=FIELDS) -> str:
    """The sentence without its window prefix and final full stop."""
    sentence = describe_rule(parse_rule(text, fields, actions), actions, window)
    prefix = f"In a window of up to {window} consecutive steps, " if window else "In a window of consecutive steps, "
    assert sentence.startswith(prefix) and sentence.endswith("."), sentence
    return sentence[len(prefix):-1]


def test_the_sentence_says_the_window_and_takes_a_rule_or_its_ast() -> None:
    rule = parse_rule("COUNT(action > 0) > 5", ["stock"], ("buy_0", "buy_10", "buy_20"))
    assert describe_rule(rule, ("buy_0", "buy_10", "buy_20"), 7) == (
        "In a window of up to 7 consecutive steps, the action is not buy_0 on more than 5 steps.")
    assert describe_rule(rule.ast, ("buy_0", "buy_10", "buy_20"), 7) == describe_rule(rule, ("buy_0", "buy_10", "buy_20"), 7)
    assert describe_rule(rule, (), None) == "In a window of consecutive steps, the action is above 0 on more than 5 steps."


@pytest.mark.parametrize("text, expected", [
    ("COUNT(x > 1) > 2", "x is above 1 on more than 2 steps"),
    ("COUNT(x >= 1) >= 2", "x is at least 1 on at least 2 steps"),
    ("COUNT(x < 1) < 2", "x is below 1 on fewer than 2 steps"),
    ("COUNT(x <= 1) <= 2", "x is at most 1 on at most 2 steps"),
    ("COUNT(x == 1) == 2", "x is 1 on exactly 2 steps"),
    ("COUNT(x <> 1) != 2", "x is not 1 on a number of steps other than 2"),
    ("COUNT(x = y) >= 1", "x is y on at least one step"),
    ("COUNT(x > 0.9) == 0", "x is above 0.9 on no step"),  # 0.9 is stored as float32 0.899999976
    ("COUNT(speed) > 1", "speed is not 0 on more than 1 step"),  # a number counts where it is nonzero
])
def test_count_and_each_comparison(text: str, expected: str) -> None:
    assert body(text) == expected


@pytest.mark.parametrize("text, expected", [
    ("COUNT(x > 1) > 5", "x is above 1 on more than 5 steps (never: a window has at most 5 steps)"),
    ("COUNT(x > 1) >= 6", "x is above 1 on at least 6 steps (never: a window has at most 5 steps)"),
    ("COUNT(x > 1) == 2.5", "x is above 1 on exactly 2.5 steps (never: a window has at most 5 steps)"),
    ("COUNT(x > 1) >= 5", "x is above 1 on at least 5 steps"),
])
def test_a_count_no_window_can_reach_is_flagged(text: str, expected: str) -> None:
    assert body(text) == expected


@pytest.mark.parametrize("text, expected", [
    ("SUM(speed) > 10", "the sum of speed is above 10"),
    ("MEAN(speed) <= 0.2", "the mean of speed is at most 0.2"),
    ("MIN(x) >= 1", "the lowest value of x is at least 1"),
    ("MAX(y) < -2", "the highest value of y is below -2"),
    ("SUM(action == turn) >= 2", "the action is turn on at least 2 steps"),  # SUM of a condition counts
    ("MEAN(x > 1) > 0.5", "x is above 1 on more than 50% of the steps"),
    ("MEAN(x > 1) > 2", "the fraction of steps where x is above 1 is above 2"),
    ("MEAN(x > 1) != 0.5", "x is above 1 on a share of the steps other than 50%"),
])
def test_each_aggregate(text: str, expected: str) -> None:
    assert body(text) == expected


@pytest.mark.parametrize("text, expected", [
    ("MIN(x > 1) == 1", "x is above 1 on every step"),
    ("MIN(x > 1) < 1", "x is at most 1 on at least one step"),
    ("MAX(x > 1) >= 1", "x is above 1 on at least one step"),
    ("MAX(x > 1) == 0", "x is at most 1 on every step"),
    ("MAX(x > 1) >= 0", "x is above 1 on any number of steps (always true)"),
    ("MIN(x > 1) > 1", "x is above 1 on no number of steps (never true)"),
])
def test_min_and_max_of_a_condition_say_every_or_some_step(text: str, expected: str) -> None:
    assert body(text) == expected


@pytest.mark.parametrize("described, same", [
    ("MIN(x > 1) == 1", "COUNT(x > 1) == 4"),    # on every step (windows of 4 steps below)
    ("MIN(x > 1) < 1", "COUNT(x <= 1) >= 1"),
    ("MAX(x > 1) >= 1", "COUNT(x > 1) >= 1"),
    ("MAX(x > 1) == 0", "COUNT(x <= 1) == 4"),
    ("NOT COUNT(x > 1) > 2", "COUNT(x > 1) <= 2"),
    ("NOT (MIN(x > 1) == 1 OR COUNT(y > 0) > 1)", "COUNT(x <= 1) >= 1 AND COUNT(y > 0) <= 1"),
])
def test_the_rewritten_reading_holds_on_the_same_windows(described: str, same: str) -> None:
    """What the sentence says (every / some step, NOT pushed inwards) is what evaluation does."""
    rng = np.random.default_rng(0)
    states = rng.integers(0, 3, size=(400, 5, 3)).astype(np.float32)
    actions = rng.integers(0, 2, size=(400, 4))
    lengths = np.full(400, 4)
    a = parse_rule(described, FIELDS, GRID).evaluate(states, actions, lengths)
    b = parse_rule(same, FIELDS, GRID).evaluate(states, actions, lengths)
    assert a.any() and not a.all() and (a == b).all()


@pytest.mark.parametrize("text, expected", [
    ("COUNT(prev(x) > 1) > 0", "x at the previous step is above 1 on at least one step"),
    ("COUNT(delta(y) != 0) >= 3", "the change in y since the previous step is not 0 on at least 3 steps"),
    ("COUNT(-x < 0) > 1", "-x is below 0 on more than 1 step"),
    ("COUNT(-(x + y) < 0) > 1", "minus (x + y) is below 0 on more than 1 step"),
    ("COUNT(x + y * 2 > 3) > 1", "x + y * 2 is above 3 on more than 1 step"),
    ("COUNT((x + y) * 2 > 3) > 1", "(x + y) * 2 is above 3 on more than 1 step"),
    ("COUNT(x - (y - 1) > 0) > 1", "x - (y - 1) is above 0 on more than 1 step"),
    ("COUNT(x - y - 1 > 0) > 1", "x - y - 1 is above 0 on more than 1 step"),
    ("COUNT(x / (y + 1) > 0) > 1", "x / (y + 1) is above 0 on more than 1 step"),
    ("COUNT(prev(x) + 1 > 0) > 1", "(x at the previous step) + 1 is above 0 on more than 1 step"),
    ("COUNT(delta(x + y) > 0) > 1", "the change in (x + y) since the previous step is above 0 on more than 1 step"),
    ("COUNT(action + 1 > 1) > 1", "the action + 1 is above 1 on more than 1 step"),
])
def test_numbers_prev_delta_and_arithmetic(text: str, expected: str) -> None:
    assert body(text) == expected


@pytest.mark.parametrize("text, expected", [
    ("COUNT(x > 1 AND y < 2) > 1", "(x is above 1 and y is below 2) on more than 1 step"),
    ("COUNT(x > 1 OR y < 2 AND speed == 0) > 1", "(x is above 1 or (y is below 2 and speed is 0)) on more than 1 step"),
    ("COUNT(NOT x > 1) > 1", "x is at most 1 on more than 1 step"),
    ("COUNT(NOT (x > 1 AND y < 2)) > 1", "(x is at most 1 or y is at least 2) on more than 1 step"),
    ("COUNT(NOT NOT x == 1) > 1", "x is 1 on more than 1 step"),
])
def test_and_or_not_of_step_conditions(text: str, expected: str) -> None:
    assert body(text) == expected


@pytest.mark.parametrize("text, expected", [
    ("COUNT(x > 1) > 1 AND MAX(y) > 2", "x is above 1 on more than 1 step, and the highest value of y is above 2"),
    ("COUNT(x > 1) > 1 OR MAX(y) > 2", "x is above 1 on more than 1 step, or the highest value of y is above 2"),
    ("(COUNT(x > 1) > 1 OR MAX(y) > 2) AND MIN(y) < 0",
     "(x is above 1 on more than 1 step, or the highest value of y is above 2), and the lowest value of y is below 0"),
    ("NOT COUNT(x > 1) > 1", "x is above 1 on at most 1 step"),
    ("NOT MAX(y) > 2", "the highest value of y is at most 2"),
    ("NOT (COUNT(x > 1) > 1 AND MAX(y) > 2)", "x is above 1 on at most 1 step, or the highest value of y is at most 2"),
    ("NOT (COUNT(x > 1) > 1 AND MAX(y) > 2) AND MIN(y) < 0",
     "(x is above 1 on at most 1 step, or the highest value of y is at most 2), and the lowest value of y is below 0"),
])
def test_and_or_not_of_conditions(text: str, expected: str) -> None:
    assert body(text) == expected


@pytest.mark.parametrize("text, expected", [
    ("COUNT(action == turn) >= 3", "the action is turn on at least 3 steps"),
    ("COUNT(action == 1) >= 3", "the action is turn on at least 3 steps"),
    ("COUNT(0 == action) >= 3", "the action is forward on at least 3 steps"),
    ("COUNT(action != turn) >= 3", "the action is forward on at least 3 steps"),
    ("COUNT(action) >= 3", "the action is turn on at least 3 steps"),
    ("COUNT(prev(action) == turn AND action == turn) >= 1",
     "(the action at the previous step is turn and the action is turn) on at least one step"),
    ("COUNT(action >= 0) >= 1", "the action is any action on at least one step"),
    ("COUNT(action == 7) >= 1", "the action is 7 (no such action) on at least one step"),
    ("COUNT(action == x) >= 1", "the action is x on at least one step"),
])
def test_gridworld_action_names(text: str, expected: str) -> None:
    assert body(text) == expected


@pytest.mark.parametrize("text, expected", [
    ("COUNT(action = lane_left OR action = lane_right) >= 3", "the action is lane_left or lane_right on at least 3 steps"),
    ("COUNT(NOT (action == idle)) > 2", "the action is not idle on more than 2 steps"),
    ("COUNT(action > 1 AND action < 4) > 2", "the action is lane_right or faster on more than 2 steps"),
    ("COUNT(action < 4) > 2", "the action is not slower on more than 2 steps"),
    ("MEAN(action == faster) >= 0.25", "the action is faster on at least 25% of the steps"),
    ("MIN(action != slower) == 1", "the action is not slower on every step"),
])
def test_highway_action_names(text: str, expected: str) -> None:
    assert body(text, HIGHWAY) == expected


def test_more_than_four_named_actions_are_written_as_a_comparison() -> None:
    many = tuple(f"a{i}" for i in range(8))
    assert body("COUNT(action > 1) >= 1", many) == "the action is above 1 on at least one step"
    assert body("COUNT(action > 4) >= 1", many) == "the action is a5, a6 or a7 on at least one step"


@pytest.mark.parametrize("env", BUILTIN_TASKS)
def test_each_environment_names_its_actions(env: str) -> None:
    task = get_task(env)
    window = task.defaults["l"]
    last = task.actions[-1]
    rule = parse_rule(f"COUNT(action == {last}) >= 1", task.feature_names, task.actions)
    assert describe_rule(rule, task.actions, window) == (
        f"In a window of up to {window} consecutive steps, the action is {last} on at least one step.")
    feature = task.feature_names[0]
    rule = parse_rule(f"MAX({feature}) > 0 AND COUNT(action != {task.actions[0]}) > 1", task.feature_names, task.actions)
    others = task.actions[1:]
    named = others[0] if len(others) == 1 else f"not {task.actions[0]}"
    assert describe_rule(rule, task.actions, window) == (
        f"In a window of up to {window} consecutive steps, the highest value of {feature} is above 0, "
        f"and the action is {named} on more than 1 step.")


def test_deep_rules_within_the_parser_limit_are_described() -> None:
    assert MAX_RULE_DEPTH > 92
    assert body(f"COUNT({'NOT ' * 90}x > 1) > 0") == "x is above 1 on at least one step"
    assert body(f"COUNT({'NOT ' * 89}x > 1) > 0") == "x is at most 1 on at least one step"
    sums = " + ".join(["x"] * 40)
    assert body(f"MAX({sums}) > 0") == f"the highest value of {sums} is above 0"


def test_every_node_kind_is_covered_here() -> None:
    """The AST's node kinds are the ones the tests above describe; a new kind needs a sentence and a test."""
    assert set(A.Expr.__args__) == {A.Num, A.Field, A.Action, A.Prev, A.Delta, A.Neg, A.BinOp, A.Compare, A.BoolOp, A.Not}
    assert set(A.Cond.__args__) == {A.Condition, A.RuleAnd, A.RuleOr, A.RuleNot}
