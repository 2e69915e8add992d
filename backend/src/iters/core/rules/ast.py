"""AST of the rule language. Every node records its source span (0-based ``pos``/``end`` offsets).

Expression nodes have a static type: ``"num"`` (float, NaN = undefined) or ``"bool"``.
Condition nodes (``Condition``, ``RuleAnd``, ``RuleOr``, ``RuleNot``) evaluate to one bool per window.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Union

ValueType = Literal["num", "bool"]


@dataclass(frozen=True)
class Span:
    pos: int
    end: int


@dataclass(frozen=True)
class Num:
    value: float
    span: Span
    type: ValueType = "num"


@dataclass(frozen=True)
class Field:
    """A state feature (``index`` into the per-step feature vector is resolved at evaluation)."""

    name: str
    span: Span
    type: ValueType = "num"


@dataclass(frozen=True)
class Action:
    span: Span
    type: ValueType = "num"


@dataclass(frozen=True)
class Prev:
    """``prev(x)``: x at the previous step of the window (undefined at the first step)."""

    arg: "Expr"
    span: Span
    type: ValueType = "num"


@dataclass(frozen=True)
class Delta:
    """``delta(x) = x - prev(x)``."""

    arg: "Expr"
    span: Span
    type: ValueType = "num"


@dataclass(frozen=True)
class Neg:
    arg: "Expr"
    span: Span
    type: ValueType = "num"


@dataclass(frozen=True)
class BinOp:
    op: str  # + - * /
    left: "Expr"
    right: "Expr"
    span: Span
    type: ValueType = "num"


@dataclass(frozen=True)
class Compare:
    op: str  # < <= > >= == !=
    left: "Expr"
    right: "Expr"
    span: Span
    type: ValueType = "bool"


@dataclass(frozen=True)
class BoolOp:
    op: str  # and | or
    left: "Expr"
    right: "Expr"
    span: Span
    type: ValueType = "bool"


@dataclass(frozen=True)
class Not:
    arg: "Expr"
    span: Span
    type: ValueType = "bool"


Expr = Union[Num, Field, Action, Prev, Delta, Neg, BinOp, Compare, BoolOp, Not]


@dataclass(frozen=True)
class Condition:
    """``AGG(expr) CMP number``."""

    agg: str  # count | sum | mean | min | max
    expr: Expr
    op: str
    threshold: float
    span: Span


@dataclass(frozen=True)
class RuleAnd:
    left: "Cond"
    right: "Cond"
    span: Span


@dataclass(frozen=True)
class RuleOr:
    left: "Cond"
    right: "Cond"
    span: Span


@dataclass(frozen=True)
class RuleNot:
    arg: "Cond"
    span: Span


Cond = Union[Condition, RuleAnd, RuleOr, RuleNot]
