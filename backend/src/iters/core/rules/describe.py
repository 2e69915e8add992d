"""One plain English sentence saying what a parsed rule matches, for the rule box of the marking UI.

``describe_rule(parse_rule("COUNT(action > 0) > 5", fields, actions), actions, window=7)`` is
"In a window of up to 7 consecutive steps, the action is not buy_0 on more than 5 steps."

The sentence follows the evaluation semantics of :mod:`.evaluate`: a rule holds on a window of up to
``window`` consecutive steps; COUNT/SUM/MEAN of a condition count or average the steps where it holds;
MIN/MAX of a condition are 1 when it holds on every / on some step. Comparisons of the action (or its
previous value) with a number use the task's action names. NOT is pushed inwards (De Morgan, negated
comparisons), so the sentence has no "it is not the case that".
"""
from __future__ import annotations

import operator
from typing import Callable, Sequence

from . import ast as A
from .parser import Rule

_OPS: dict[str, Callable[[float, float], bool]] = {
    "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge, "==": operator.eq, "!=": operator.ne,
}
_WORDS = {"<": "is below", "<=": "is at most", ">": "is above", ">=": "is at least", "==": "is", "!=": "is not"}
_NEGATED = {"<": ">=", "<=": ">", ">": "<=", ">=": "<", "==": "!=", "!=": "=="}
_FLIPPED = {"<": ">", "<=": ">=", ">": "<", ">=": "<=", "==": "==", "!=": "!="}  # a op b  <=>  b op' a
_HOW_MANY = {">": "more than", ">=": "at least", "<": "fewer than", "<=": "at most", "==": "exactly"}
_MAX_LISTED = 4  # action names listed in "the action is a, b or c"; more are written as a comparison


def describe_rule(rule: Rule | A.Cond, actions: Sequence[str] = (), window: int | None = None) -> str:
    """The sentence for ``rule`` (a :class:`.parser.Rule` or its AST); ``actions`` are the task's action
    names in id order, ``window`` the longest window l (None: the sentence says "a window")."""
    ast = rule.ast if isinstance(rule, Rule) else rule
    body = _Describer(tuple(actions), window).cond(ast, negate=False)
    where = f"In a window of up to {window} consecutive steps" if window else "In a window of consecutive steps"
    return f"{where}, {body}."


def _num(x: float) -> str:
    """A threshold or constant as written: numbers are float32, so 0.9 is 0.899999976; show 6 digits."""
    return f"{x:.6g}"


class _Describer:
    def __init__(self, actions: tuple[str, ...], window: int | None):
        self.actions = actions
        self.window = window

    # --- conditions: AGG(expr) CMP number, joined by AND / OR / NOT ---
    def cond(self, node: A.Cond, negate: bool) -> str:
        if isinstance(node, A.RuleNot):
            return self.cond(node.arg, not negate)
        if isinstance(node, (A.RuleAnd, A.RuleOr)):
            is_and = isinstance(node, A.RuleAnd) != negate  # De Morgan under NOT
            kind = A.RuleAnd if is_and else A.RuleOr
            parts = [self._cond_part(child, negate, kind) for child in (node.left, node.right)]
            return f"{parts[0]}, {'and' if is_and else 'or'} {parts[1]}"
        return self.condition(node, negate)

    def _cond_part(self, node: A.Cond, negate: bool, kind: type) -> str:
        """A side of AND/OR: a group of the other kind is parenthesised (NOT may turn one into the other)."""
        inner = node
        flips = negate
        while isinstance(inner, A.RuleNot):
            inner, flips = inner.arg, not flips
        text = self.cond(node, negate)
        if isinstance(inner, (A.RuleAnd, A.RuleOr)):
            inner_is_and = isinstance(inner, A.RuleAnd) != flips
            if inner_is_and != (kind is A.RuleAnd):
                return f"({text})"
        return text

    def condition(self, node: A.Condition, negate: bool) -> str:
        op = _NEGATED[node.op] if negate else node.op
        t = node.threshold
        expr = node.expr
        if node.agg == "count" or (node.agg == "sum" and expr.type == "bool"):
            what = self.quantified(expr if expr.type == "bool" else A.Compare(
                "!=", expr, A.Num(0.0, expr.span), expr.span), False)
            return f"{what} {self._steps(op, t)}"
        if expr.type == "bool":
            if node.agg == "mean":
                return self._fraction(expr, op, t)
            return self._every_or_some(node.agg, expr, op, t)
        name = {"sum": "the sum of", "mean": "the mean of", "min": "the lowest value of", "max": "the highest value of"}
        return f"{name[node.agg]} {self.number(expr)} {_WORDS[op]} {_num(t)}"

    def _steps(self, op: str, n: float) -> str:
        """"on at least 3 steps" and the like, with a note when no window of ``self.window`` steps can have it."""
        if (op, n) in ((">=", 1.0), (">", 0.0)):
            text = "on at least one step"
        elif (op, n) in (("<", 1.0), ("<=", 0.0), ("==", 0.0)):
            text = "on no step"
        elif op == "!=":
            text = f"on a number of steps other than {_num(n)}"
        else:
            text = f"on {_HOW_MANY[op]} {_num(n)} step{'' if n == 1 else 's'}"
        w = self.window
        if w and ((op == ">" and n >= w) or (op == ">=" and n > w) or (op == "==" and (n > w or n != int(n)))):
            text += f" (never: a window has at most {w} steps)"
        return text

    def _fraction(self, expr: A.Expr, op: str, t: float) -> str:
        what = self.quantified(expr, False)
        if 0.0 <= t <= 1.0:
            share = f"a share of the steps other than {_num(100 * t)}%" if op == "!=" else (
                f"{_HOW_MANY[op]} {_num(100 * t)}% of the steps")
            return f"{what} on {share}"
        return f"the fraction of steps where {what} {_WORDS[op]} {_num(t)}"

    def _every_or_some(self, agg: str, expr: A.Expr, op: str, t: float) -> str:
        """MIN/MAX of a condition are 0 or 1: say for which of the two the comparison holds."""
        allowed = {v for v in (0.0, 1.0) if _OPS[op](v, t)}
        if allowed == {0.0, 1.0}:
            return f"{self.quantified(expr, False)} on any number of steps (always true)"
        if not allowed:
            return f"{self.quantified(expr, False)} on no number of steps (never true)"
        if (agg == "min") == (allowed == {1.0}):  # MIN = 1: every step; MAX = 0: no step holds
            return f"{self.quantified(expr, agg == 'max')} on every step"
        return f"{self.quantified(expr, agg == 'min')} on at least one step"

    # --- step conditions ---
    def quantified(self, node: A.Expr, negate: bool) -> str:
        """A step condition followed by "on N steps": AND/OR of several comparisons is parenthesised."""
        text = self.boolean(node, negate)
        inner = node
        while isinstance(inner, A.Not):
            inner = inner.arg
        if isinstance(inner, A.BoolOp) and self._action_text(node, negate) is None:
            return f"({text})"
        return text

    def boolean(self, node: A.Expr, negate: bool) -> str:
        named = self._action_text(node, negate)
        if named is not None:
            return named
        if isinstance(node, A.Not):
            return self.boolean(node.arg, not negate)
        if isinstance(node, A.BoolOp):
            is_and = (node.op == "and") != negate  # De Morgan under NOT
            parts = []
            for child in (node.left, node.right):
                text = self.boolean(child, negate)
                inner, flips = child, negate
                while isinstance(inner, A.Not):
                    inner, flips = inner.arg, not flips
                if (isinstance(inner, A.BoolOp) and ((inner.op == "and") != flips) != is_and
                        and self._action_text(child, negate) is None):
                    text = f"({text})"
                parts.append(text)
            return f"{parts[0]} {'and' if is_and else 'or'} {parts[1]}"
        if isinstance(node, A.Compare):
            return self.compare(node, negate)
        raise TypeError(f"not a condition: {node!r}")  # pragma: no cover (the parser types every operand)

    def compare(self, node: A.Compare, negate: bool) -> str:
        op = _NEGATED[node.op] if negate else node.op
        left, right = node.left, node.right
        if isinstance(left, A.Num) and _action_subject(right):
            left, right, op = right, left, _FLIPPED[op]
        text = f"{self.number(left)} {_WORDS[op]} {self.number(right)}"
        if _action_subject(left) and isinstance(right, A.Num) and self.actions and not self._action_ids(node, negate)[1]:
            text += " (no such action)"
        return text

    def _action_ids(self, node: A.Expr, negate: bool) -> tuple[str, frozenset[int]] | None:
        """For comparisons of one action subject with numbers (joined by AND/OR/NOT): the subject and the
        ids of the actions for which the condition holds; None for any other condition."""
        if isinstance(node, A.Not):
            return self._action_ids(node.arg, not negate)
        if isinstance(node, A.BoolOp):
            left, right = self._action_ids(node.left, negate), self._action_ids(node.right, negate)
            if left is None or right is None or left[0] != right[0]:
                return None
            is_and = (node.op == "and") != negate
            return left[0], (left[1] & right[1]) if is_and else (left[1] | right[1])
        if not isinstance(node, A.Compare):
            return None
        op = _NEGATED[node.op] if negate else node.op
        left, right = node.left, node.right
        if isinstance(left, A.Num):
            left, right, op = right, left, _FLIPPED[op]
        subject = _action_subject(left)
        if subject is None or not isinstance(right, A.Num):
            return None
        return subject, frozenset(i for i in range(len(self.actions)) if _OPS[op](float(i), right.value))

    def _action_text(self, node: A.Expr, negate: bool) -> str | None:
        """"the action is turn" / "is not buy_0" / "is lane_left or lane_right", when the task names its
        actions and the condition is on the action alone; None otherwise (it is then written out)."""
        found = self._action_ids(node, negate) if self.actions else None
        if found is None or not found[1]:
            return None
        subject, ids = found
        names = [a for i, a in enumerate(self.actions) if i in ids]
        others = [a for i, a in enumerate(self.actions) if i not in ids]
        if not others:
            return f"{subject} is any action"
        if len(others) == 1 and len(names) > 1:
            return f"{subject} is not {others[0]}"
        if len(names) <= _MAX_LISTED:
            return f"{subject} is {_or_list(names)}"
        return None

    # --- numbers ---
    def number(self, node: A.Expr) -> str:
        if isinstance(node, A.Num):
            return _num(node.value)
        if isinstance(node, A.Field):
            return node.name
        if isinstance(node, A.Action):
            return "the action"
        if isinstance(node, A.Prev):
            return f"{self._operand(node.arg)} at the previous step"
        if isinstance(node, A.Delta):
            return f"the change in {self._operand(node.arg)} since the previous step"
        if isinstance(node, A.Neg):
            sign = "-" if isinstance(node.arg, (A.Num, A.Field)) else "minus "
            return f"{sign}{self._operand(node.arg)}"
        if isinstance(node, A.BinOp):
            left = self._operand(node.left, node.op, right=False)
            right = self._operand(node.right, node.op, right=True)
            return f"{left} {node.op} {right}"
        raise TypeError(f"not a number: {node!r}")  # pragma: no cover (the parser types every operand)

    def _operand(self, node: A.Expr, parent_op: str | None = None, right: bool = False) -> str:
        """A sub-expression, parenthesised where its words or operators would otherwise run together."""
        text = self.number(node)
        if isinstance(node, (A.Num, A.Field, A.Action)) or (
                isinstance(node, A.Neg) and isinstance(node.arg, (A.Num, A.Field))):
            return text
        if isinstance(node, A.BinOp) and parent_op is not None:
            tight = {"+": 1, "-": 1, "*": 2, "/": 2}
            if tight[node.op] > tight[parent_op] or (tight[node.op] == tight[parent_op] and not right):
                return text
        return f"({text})"


def _action_subject(node: A.Expr) -> str | None:
    """"the action" or "the action at the previous step" for an action-valued expression, else None."""
    if isinstance(node, A.Action):
        return "the action"
    if isinstance(node, A.Prev) and isinstance(node.arg, A.Action):
        return "the action at the previous step"
    return None


def _or_list(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"
