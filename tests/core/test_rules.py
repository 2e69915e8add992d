"""Rule language: parsing, positioned errors, typing, and vectorised vs naive evaluation."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from iters.core.rules import Rule, RuleError, parse_rule
from iters.core.rules import ast as A

FIELDS = ["speed", "y", "stock"]


def test_parses_paper_rules_case_insensitive():
    r = parse_rule("COUNT(action > 0) > 5", ["stock"])
    assert isinstance(r, Rule) and r.text == "COUNT(action > 0) > 5"
    assert r.fields_used == () and r.uses_action
    r2 = parse_rule("count(Speed != PREV(speed)) > 2 and Not max(y) <= -0.5", FIELDS)
    assert r2.fields_used == ("speed", "y")
    assert isinstance(r2.ast, A.RuleAnd) and isinstance(r2.ast.right, A.RuleNot)


@pytest.mark.parametrize("text,column", [
    ("COUNT(y > ) > 2", 11),
    ("COUNT(speed > 1) >", 19),
    ("COUNT(speed $ 1) > 2", 13),
    ("speed > 1", 1),
    ("COUNT(speed > 1) > 2 AND", 25),
    ("SUM(speed)) > 2", 11),
])
def test_syntax_error_names_column(text, column):
    with pytest.raises(RuleError) as ei:
        parse_rule(text, FIELDS)
    e = ei.value
    assert e.line == 1 and e.column == column, str(e)
    assert f"column {column}" in str(e)
    assert e.pos == column - 1
    assert e.to_dict()["column"] == column


def test_rule_error_pickles():
    import pickle

    with pytest.raises(RuleError) as ei:
        parse_rule("COUNT(sped > 1) > 2", FIELDS)
    e2 = pickle.loads(pickle.dumps(ei.value))
    assert (e2.message, e2.column, e2.end_column, e2.pos, str(e2)) == (
        ei.value.message, 7, 11, 6, str(ei.value))


def test_multiline_error_position():
    with pytest.raises(RuleError) as ei:
        parse_rule("COUNT(speed > 1) > 2\nAND MAX(spd) < 3", FIELDS)
    assert (ei.value.line, ei.value.column) == (2, 9)
    assert "line 2, column 9" in str(ei.value)


def test_unknown_field_points_at_name_with_hint():
    with pytest.raises(RuleError) as ei:
        parse_rule("COUNT(sped > 1) > 2", FIELDS)
    e = ei.value
    assert (e.column, e.end_column) == (7, 11)
    assert "'sped'" in e.message and "did you mean 'speed'" in e.message


def test_unknown_field_without_close_match_lists_names():
    with pytest.raises(RuleError) as ei:
        parse_rule("MAX(zzz) > 1", FIELDS)
    assert "known names: speed, y, stock, action" in ei.value.message


@pytest.mark.parametrize("text,column,words", [
    ("COUNT(speed AND y > 1) > 1", 7, "AND needs a condition"),
    ("COUNT((speed > 1) + 1) > 0", 8, "'+' needs a number"),
    ("COUNT((speed > 1) == 1) > 0", 8, "comparison"),
    ("COUNT(NOT speed) > 0", 11, "NOT needs a condition"),
    ("MAX(prev(y > 0)) > 0", 10, "prev() needs a number"),
])
def test_type_errors(text, column, words):
    with pytest.raises(RuleError) as ei:
        parse_rule(text, FIELDS)
    assert ei.value.column == column and words in ei.value.message


def test_empty_rule_is_error():
    with pytest.raises(RuleError):
        parse_rule("   ", FIELDS)


def _one(states, actions, L=None):
    s = np.asarray(states, dtype=np.float32)
    if s.ndim == 1:
        s = s[:, None]
    a = np.asarray(actions)
    return s[None], a[None], np.array([len(a) if L is None else L])


def test_prev_counts_changes_and_respects_length():
    r = parse_rule("COUNT(speed != prev(speed)) > 2", ["speed"])
    s, a, L = _one([1, 2, 2, 3, 4], [0] * 5)
    assert r.evaluate(s, a, L)[0]
    assert not r.evaluate(s, a, np.array([4]))[0]  # only 2 changes in the first 4 steps
    # the final-state row is not a step
    s6 = np.concatenate([s, np.full((1, 1, 1), 9.0)], axis=1)
    assert r.evaluate(s6, a, np.array([4])).tolist() == [False]


def test_inventory_rule_and_semantics_of_aggregates():
    r = parse_rule("COUNT(action > 0) > 5", ["stock"])
    s = np.zeros((3, 7, 1))
    a = np.array([[1, 1, 1, 1, 1, 1, 0], [1, 1, 1, 1, 1, 0, 0], [1, 1, 1, 1, 1, 1, 1]])
    assert r.evaluate(s, a, np.array([7, 7, 5])).tolist() == [True, False, False]
    assert parse_rule("COUNT(action) = 2", ["s"]).evaluate(*_one([0, 0, 0], [0, 3, 2]))[0]
    assert parse_rule("MEAN(action > 0) >= 0.5", ["s"]).evaluate(*_one([0] * 4, [0, 1, 1, 0]))[0]
    # MIN of nothing defined is undefined -> False; SUM of nothing is 0
    s1, a1, L1 = _one([5], [0])
    assert not parse_rule("MIN(delta(s)) < 100", ["s"]).evaluate(s1, a1, L1)[0]
    assert parse_rule("SUM(delta(s)) == 0", ["s"]).evaluate(s1, a1, L1)[0]
    # division by zero is undefined
    assert not parse_rule("MAX(s / action) > -1e9", ["s"]).evaluate(s1, a1, L1)[0]


def test_numbers_have_feature_precision():
    s, a, L = _one(np.float32([0.9, 0.3]), [0, 0])
    assert parse_rule("MIN(y) >= 0.9 OR MAX(y) == 0.3", ["y"]).evaluate(s, a, np.array([1]))[0]
    assert parse_rule("MIN(y) == 0.3", ["y"]).evaluate(s, a, L)[0]


def test_feature_index_mapping_and_missing_feature():
    r = parse_rule("MAX(y) > 0.5", FIELDS)
    s = np.zeros((1, 2, 5), dtype=np.float32)
    s[0, 1, 4] = 1.0
    assert r.evaluate(s, np.zeros((1, 2)), np.array([2]), {"y": 4})[0]
    with pytest.raises(KeyError, match="'y'"):
        r.evaluate(s, np.zeros((1, 2)), np.array([2]), {"speed": 0})


def test_matching_steps_marks_covered_steps():
    r = parse_rule("COUNT(action > 0) > 2", ["s"])
    acts = np.array([0, 1, 1, 1, 0, 0, 0, 0, 1])
    m = r.matching_steps(np.zeros((10, 1)), acts, window=4)
    assert m.tolist() == [True, True, True, True, True, False, False, False, False]
    assert r.matching_steps(np.zeros((3, 1)), np.array([1, 1]), window=4).tolist() == [False, False]
    assert parse_rule("COUNT(action > 0) > 1", ["s"]).matching_steps(
        np.zeros((2, 1)), np.array([1, 1]), window=4).tolist() == [True, True]


# ---------- property test: vectorised == naive per-window scalar interpretation ----------

NAMES = ["speed", "y", "action"]


def num_expr(depth: int):
    leaf = st.one_of(st.sampled_from(NAMES), st.sampled_from(["0", "1", "2", "0.5"]))
    if depth == 0:
        return leaf
    sub = num_expr(depth - 1)
    return st.one_of(
        leaf,
        st.builds(lambda a, op, b: f"({a} {op} {b})", sub, st.sampled_from("+-*/"), sub),
        st.builds(lambda a: f"prev({a})", sub),
        st.builds(lambda a: f"delta({a})", sub),
        st.builds(lambda a: f"prev({a})", leaf),
        st.builds(lambda a: f"-{a}", sub),
    )


def bool_expr(depth: int):
    cmp = st.builds(lambda a, op, b: f"{a} {op} {b}", num_expr(depth),
                    st.sampled_from(["<", "<=", ">", ">=", "==", "!=", "="]), num_expr(depth))
    if depth == 0:
        return cmp
    sub = bool_expr(depth - 1)
    return st.one_of(
        cmp,
        st.builds(lambda a, op, b: f"({a} {op} {b})", sub, st.sampled_from(["AND", "OR"]), sub),
        st.builds(lambda a: f"NOT ({a})", sub),
    )


condition = st.builds(
    lambda agg, e, op, c: f"{agg}({e}) {op} {c}",
    st.sampled_from(["COUNT", "SUM", "MEAN", "MIN", "MAX"]),
    st.one_of(num_expr(2), bool_expr(1)),
    st.sampled_from(["<", "<=", ">", ">=", "==", "!="]),
    st.sampled_from(["0", "1", "2", "-1", "0.5"]),
)
rule_text = st.one_of(
    condition,
    st.builds(lambda a, op, b: f"{a} {op} {b}", condition, st.sampled_from(["AND", "OR"]), condition),
    st.builds(lambda a: f"NOT ({a})", condition),
)


def naive_eval(rule: Rule, states, actions, length) -> bool:
    """Scalar, per-step reference interpretation of the documented semantics."""
    fi = {"speed": 0, "y": 1}

    def ex(node, t):
        if t < 0:
            return math.nan
        if isinstance(node, A.Num):
            return node.value
        if isinstance(node, A.Field):
            return float(states[t][fi[node.name]])
        if isinstance(node, A.Action):
            return float(actions[t])
        if isinstance(node, A.Prev):
            return ex(node.arg, t - 1)
        if isinstance(node, A.Delta):
            return ex(node.arg, t) - ex(node.arg, t - 1)
        if isinstance(node, A.Neg):
            return -ex(node.arg, t)
        if isinstance(node, A.BinOp):
            a, b = ex(node.left, t), ex(node.right, t)
            if node.op == "/":
                return math.nan if b == 0 or math.isnan(b) else a / b
            return {"+": a + b, "-": a - b, "*": a * b}[node.op]
        if isinstance(node, A.Compare):
            return cmp(node.op, ex(node.left, t), ex(node.right, t))
        if isinstance(node, A.BoolOp):
            a, b = ex(node.left, t), ex(node.right, t)
            return (a and b) if node.op == "and" else (a or b)
        if isinstance(node, A.Not):
            return not ex(node.arg, t)
        raise TypeError(node)

    def cmp(op, a, b):
        if math.isnan(a) or math.isnan(b):
            return False
        return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b, "==": a == b, "!=": a != b}[op]

    def cond(node):
        if isinstance(node, A.RuleAnd):
            return cond(node.left) and cond(node.right)
        if isinstance(node, A.RuleOr):
            return cond(node.left) or cond(node.right)
        if isinstance(node, A.RuleNot):
            return not cond(node.arg)
        vals = []
        for t in range(length):
            v = ex(node.expr, t)
            v = float(v) if isinstance(v, bool) else v
            if not math.isnan(v):
                vals.append(v)
        if node.agg == "count":
            agg = float(sum(1 for v in vals if v != 0))
        elif node.agg == "sum":
            agg = float(sum(vals))
        elif not vals:
            agg = math.nan
        else:
            agg = {"mean": sum(vals) / len(vals), "min": min(vals), "max": max(vals)}[node.agg]
        return cmp(node.op, agg, node.threshold)

    return cond(rule.ast)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=rule_text, seed=st.integers(0, 2**31 - 1))
@example(text="COUNT(speed != prev(speed)) > 1", seed=1)
@example(text="MAX(delta(y) / action) != 0", seed=2)
@example(text="MEAN(prev(prev(speed))) >= 0 OR NOT (MIN(y) < 0)", seed=3)
def test_vectorised_matches_naive(text, seed):
    rule = parse_rule(text, ["speed", "y"])
    rng = np.random.default_rng(seed)
    n, L = 24, 5
    states = rng.integers(-2, 3, size=(n, L + 1, 2)).astype(np.float32)  # small ints: ties and zeros
    states[n // 2:] += rng.normal(0, 0.5, size=(n - n // 2, L + 1, 2)).astype(np.float32)
    actions = rng.integers(0, 3, size=(n, L))
    lengths = rng.integers(1, L + 1, size=n)
    got = rule.evaluate(states, actions, lengths)
    want = np.array([naive_eval(rule, states[i].astype(np.float64), actions[i], lengths[i]) for i in range(n)])
    assert got.dtype == bool and got.shape == (n,)
    np.testing.assert_array_equal(got, want, err_msg=text)


def test_action_names_stand_for_their_numbers():
    actions = ("forward", "turn")
    r = parse_rule("COUNT(action == turn) >= 2", ["orient"], actions)
    assert r.uses_action
    states = np.zeros((1, 4, 1), dtype=np.float32)
    acts = np.array([[1, 0, 1, 1]])
    same = parse_rule("COUNT(action == 1) >= 2", ["orient"])
    assert bool(r.evaluate(states, acts, np.array([4]))[0]) == bool(same.evaluate(states, acts, np.array([4]))[0]) is True
    assert not parse_rule("COUNT(action == FORWARD) >= 2", ["orient"], actions).evaluate(states, acts, np.array([4]))[0]
    # a feature of the same name wins; without the action names the name is unknown, with a hint
    assert parse_rule("COUNT(turn > 0) >= 1", ["turn"], actions).fields_used == ("turn",)
    with pytest.raises(RuleError, match="unknown name 'turn'"):
        parse_rule("COUNT(action == turn) >= 2", ["orient"])
    with pytest.raises(RuleError, match="did you mean 'turn'"):
        parse_rule("COUNT(action == trun) >= 2", ["orient"], actions)


def test_window_codec_parses_rules_with_the_task_action_names():
    from iters.core.augment import windows_satisfy
    from iters.core.encoding import WindowCodec
    from iters.core.envs.registry import get_task

    task = get_task("gridworld")
    codec = WindowCodec(task, 3)
    assert codec.action_names == tuple(task.actions)
    rule = parse_rule(f"COUNT(action == {task.actions[1]}) >= 2", codec.feature_names, codec.action_names)
    states = np.zeros((4, len(codec.feature_names)), dtype=np.float32)  # L+1 states for L = 3 actions
    window = codec.encode_segment(states, np.array([1, 1, 0]), np.random.default_rng(0))
    assert windows_satisfy(rule, window[None], codec)[0]
