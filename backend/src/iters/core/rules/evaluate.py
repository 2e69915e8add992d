"""Vectorised evaluation of a parsed rule over N windows at once (numpy; no loop over windows).

Semantics:

- A window's steps are the (state, action) pairs t = 0..length-1; steps >= length (padding) and the
  final state are not steps. Expressions evaluate to arrays of shape (N, L).
- ``prev(x)`` at step t is x at step t-1 and is undefined (NaN) at t = 0; ``delta(x) = x - prev(x)``.
  Division by zero is undefined too. Every comparison with an undefined operand is False (also ``!=``),
  so ``COUNT(speed != prev(speed))`` counts the changes of ``speed`` within the window.
- Aggregates ignore padding and undefined values: COUNT counts steps where a condition holds (or a
  number is nonzero); SUM of nothing is 0; MEAN/MIN/MAX of nothing are undefined, so their
  condition is False.
"""
from __future__ import annotations

from typing import Mapping, Protocol

import numpy as np

from . import ast as A


class ParsedRule(Protocol):
    """What evaluation reads of a parsed rule (:class:`.parser.Rule`)."""

    text: str
    ast: A.Cond

    def default_feature_index(self) -> dict[str, int]: ...

_CMP = {
    "<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal,
    "==": np.equal, "!=": np.not_equal,
}


class _Ctx:
    def __init__(self, states: np.ndarray, actions: np.ndarray, feature_index: Mapping[str, int]):
        self.states = states
        self.actions = actions
        self.fi = feature_index
        self.cols: dict[str, np.ndarray] = {}

    def column(self, name: str) -> np.ndarray:
        col = self.cols.get(name)
        if col is None:
            try:
                idx = self.fi[name]
            except KeyError:
                raise KeyError(f"feature {name!r} is not in feature_index {sorted(self.fi)}") from None
            col = self.cols[name] = self.states[:, :, idx].astype(np.float64)
        return col


def _prev(x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x, dtype=np.float64)
    out[:, 0] = np.nan
    out[:, 1:] = x[:, :-1]
    return out


def _compare(op: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    r = _CMP[op](a, b)
    if op == "!=":  # NaN != x is True in IEEE; undefined comparisons are False here
        r &= ~(np.isnan(a) | np.isnan(b))
    return r


def _expr(node: A.Expr, ctx: _Ctx) -> np.ndarray | float:
    if isinstance(node, A.Num):
        return node.value
    if isinstance(node, A.Field):
        return ctx.column(node.name)
    if isinstance(node, A.Action):
        return ctx.actions
    if isinstance(node, A.Prev):
        return _prev(_full(_expr(node.arg, ctx), ctx))
    if isinstance(node, A.Delta):
        x = _full(_expr(node.arg, ctx), ctx)
        return x - _prev(x)
    if isinstance(node, A.Neg):
        return -_expr(node.arg, ctx)
    if isinstance(node, A.BinOp):
        a, b = _expr(node.left, ctx), _expr(node.right, ctx)
        if node.op == "+":
            return a + b
        if node.op == "-":
            return a - b
        if node.op == "*":
            return a * b
        b = np.asarray(b, dtype=np.float64)
        return np.where(b == 0, np.nan, a / np.where(b == 0, 1.0, b))
    if isinstance(node, A.Compare):
        a, b = _expr(node.left, ctx), _expr(node.right, ctx)
        return _compare(node.op, np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    if isinstance(node, A.BoolOp):
        a, b = _expr(node.left, ctx), _expr(node.right, ctx)
        return (a & b) if node.op == "and" else (a | b)
    if isinstance(node, A.Not):
        return ~_expr(node.arg, ctx)
    raise TypeError(f"not an expression node: {node!r}")  # pragma: no cover


def _full(x: np.ndarray | float, ctx: _Ctx) -> np.ndarray:
    return np.broadcast_to(np.asarray(x, dtype=np.float64), ctx.actions.shape)


def _aggregate(agg: str, v: np.ndarray, is_bool: bool, valid: np.ndarray) -> np.ndarray:
    if is_bool:
        v = v.astype(np.float64)
        defined = valid
    else:
        defined = valid & ~np.isnan(v)
    if agg == "count":
        return (defined & (v != 0)).sum(axis=1).astype(np.float64)
    n = defined.sum(axis=1)
    if agg == "sum":
        return np.where(defined, v, 0.0).sum(axis=1)
    if agg == "mean":
        s = np.where(defined, v, 0.0).sum(axis=1)
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)
    if agg == "min":
        r = np.where(defined, v, np.inf).min(axis=1)
    else:
        r = np.where(defined, v, -np.inf).max(axis=1)
    return np.where(n > 0, r, np.nan)


def _cond(node: A.Cond, ctx: _Ctx, valid: np.ndarray) -> np.ndarray:
    if isinstance(node, A.Condition):
        v = _expr(node.expr, ctx)
        is_bool = node.expr.type == "bool"
        v = np.broadcast_to(np.asarray(v, dtype=bool if is_bool else np.float64), valid.shape)
        agg = _aggregate(node.agg, v, is_bool, valid)
        return _compare(node.op, agg, np.float64(node.threshold))
    if isinstance(node, A.RuleAnd):
        return _cond(node.left, ctx, valid) & _cond(node.right, ctx, valid)
    if isinstance(node, A.RuleOr):
        return _cond(node.left, ctx, valid) | _cond(node.right, ctx, valid)
    if isinstance(node, A.RuleNot):
        return ~_cond(node.arg, ctx, valid)
    raise TypeError(f"not a condition node: {node!r}")  # pragma: no cover


def evaluate_rule(rule: ParsedRule, states: np.ndarray, actions: np.ndarray, lengths: np.ndarray,
                  feature_index: Mapping[str, int] | None = None) -> np.ndarray:
    """Evaluate ``rule`` on N windows: states (N, Ls, d) with Ls >= L, actions (N, L), lengths (N,).

    Only the first L state rows are steps (an extra final-state row is ignored). Returns bool (N,).
    """
    states = np.asarray(states)
    actions = np.asarray(actions)
    lengths = np.asarray(lengths)
    if states.ndim != 3 or actions.ndim != 2 or lengths.ndim != 1:
        raise ValueError(f"expected states (N, L, d), actions (N, L), lengths (N,); got "
                         f"{states.shape}, {actions.shape}, {lengths.shape}")
    n, steps = actions.shape
    if states.shape[0] != n or lengths.shape[0] != n or states.shape[1] < steps:
        raise ValueError(f"inconsistent shapes: states {states.shape}, actions {actions.shape}, "
                         f"lengths {lengths.shape}")
    fi = feature_index if feature_index is not None else rule.default_feature_index()
    valid = np.arange(steps)[None, :] < lengths[:, None]
    ctx = _Ctx(states[:, :steps], actions.astype(np.float64), fi)
    with np.errstate(all="ignore"):
        out = _cond(rule.ast, ctx, valid)
    return np.asarray(out, dtype=bool).reshape(n)


def matching_steps(rule: ParsedRule, states: np.ndarray, actions: np.ndarray, window: int,
                   feature_index: Mapping[str, int] | None = None) -> np.ndarray:
    """For the UI: bool (T,) marking steps covered by at least one satisfying window.

    The windows are all runs of exactly ``min(window, T)`` consecutive steps of the trajectory
    (``states`` (T+1, d) or (T, d), ``actions`` (T,)); a step is marked if any window containing it
    satisfies the rule. ``prev`` is undefined at each window's first step, as in training.
    """
    actions = np.asarray(actions)
    t = actions.shape[0]
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    if t == 0:
        return np.zeros(0, dtype=bool)
    states = np.asarray(states)[:t]
    w = min(window, t)
    sw = np.lib.stride_tricks.sliding_window_view(states, w, axis=0)  # (nw, d, w)
    sw = np.moveaxis(sw, -1, 1)  # (nw, w, d)
    aw = np.lib.stride_tricks.sliding_window_view(actions, w)  # (nw, w)
    nw = aw.shape[0]
    ok = evaluate_rule(rule, sw, aw, np.full(nw, w), feature_index).astype(np.int64)
    diff = np.zeros(t + 1, dtype=np.int64)
    diff[:nw] += ok
    diff[w:w + nw] -= ok
    return np.cumsum(diff)[:t] > 0


def condition_values(rule: ParsedRule, states: np.ndarray, actions: np.ndarray,
                     feature_index: Mapping[str, int] | None = None) -> list[tuple[str, float]]:
    """The value of each ``AGG(expr)`` of the rule over one window's steps, for messages such as
    "COUNT(action > 0) = 3": (``"COUNT(expr)"`` as written, value; NaN = undefined), in rule order.

    ``states`` (L, d) or (L+1, d) and ``actions`` (L,) are the window's steps.
    """
    actions = np.asarray(actions)
    steps = actions.shape[0]
    fi = feature_index if feature_index is not None else rule.default_feature_index()
    ctx = _Ctx(np.asarray(states)[None, :steps], actions[None].astype(np.float64), fi)
    valid = np.ones((1, steps), dtype=bool)
    out: list[tuple[str, float]] = []
    todo: list[A.Cond] = [rule.ast]
    while todo:
        node = todo.pop(0)
        if isinstance(node, A.Condition):
            is_bool = node.expr.type == "bool"
            with np.errstate(all="ignore"):
                v = np.broadcast_to(np.asarray(_expr(node.expr, ctx), dtype=bool if is_bool else np.float64),
                                    valid.shape)
                value = float(_aggregate(node.agg, v, is_bool, valid)[0])
            text = rule.text[node.expr.span.pos:node.expr.span.end]
            out.append((f"{node.agg.upper()}({text})", value))
        elif isinstance(node, (A.RuleAnd, A.RuleOr)):
            todo[:0] = [node.left, node.right]
        elif isinstance(node, A.RuleNot):
            todo.insert(0, node.arg)
    return out
