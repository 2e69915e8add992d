"""Parser of the rule language (grammar.lark, LALR) into the AST of :mod:`.ast`, with positioned errors.

Typing (checked at parse time, errors point at the offending operand):

- ``+ - * /`` and unary minus need numbers; comparisons compare two numbers (a comparison of a
  condition such as ``(x > 1) == 1`` is an error: write the condition itself).
- ``AND``/``OR``/``NOT`` combine conditions (``x AND y`` on numbers is an error: write ``x != 0``).
- ``prev``/``delta`` take numbers.
- ``COUNT(e)`` counts the steps where a condition holds, or where a number is nonzero (and defined).
  ``SUM``/``MEAN``/``MIN``/``MAX`` of a condition use 1/0, so ``MEAN(action > 0)`` is a fraction.
- Numbers are rounded to float32, the precision of recorded features (so ``y >= 0.9`` holds for
  a y recorded as 0.9).
- ``action`` (any case) is the action id; other names must be task features (exact, else a unique
  case-insensitive match) or, when the task's action names are given, an action name standing for
  its number (``action == turn`` is ``action == 1`` where the actions are forward, turn). A feature
  of the same name wins. ``=`` means ``==`` and ``<>`` means ``!=``.
- A rule nests at most :data:`MAX_RULE_DEPTH` levels deep (operators, unary minus, NOT, prev/delta,
  conditions combined with AND/OR); a deeper one is a :class:`RuleError` saying so.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Mapping, Sequence

import lark
import numpy as np
from lark import Token, Tree

from . import ast as A
from .evaluate import evaluate_rule, matching_steps

_GRAMMAR = (Path(__file__).parent / "grammar.lark").read_text()
_PARSER = lark.Lark(_GRAMMAR, parser="lalr", propagate_positions=True, maybe_placeholders=False)

AGGREGATES = ("count", "sum", "mean", "min", "max")
# Deepest expression tree a rule may have. Building and evaluating a rule recurse once per level, so
# this keeps far below Python's recursion limit; real rules are a few levels deep.
MAX_RULE_DEPTH = 100
KEYWORDS = ("COUNT", "SUM", "MEAN", "MIN", "MAX", "AND", "OR", "NOT", "prev", "delta", "action")

_EXPECTED_WORDS = {
    "NUMBER": "a number",
    "NAME": "a feature name or `action`",
    "MINUS": "'-'",
    "PLUS": "'+'",
    "MULOP": "'*' or '/'",
    "LPAR": "'('",
    "RPAR": "')'",
    "AGG": "COUNT/SUM/MEAN/MIN/MAX",
    "CMP": "a comparison (<, <=, >, >=, ==, !=)",
    "AND": "AND",
    "OR": "OR",
    "NOT": "NOT",
    "PREV": "prev(",
    "DELTA": "delta(",
    "$END": "the end of the rule",
}


class RuleError(Exception):
    """A rule that does not parse or type-check. Positions: ``line``/``column`` 1-based, ``pos`` 0-based.

    ``end_column`` is the (exclusive, 1-based) column just after the offending text.
    """

    def __init__(self, message: str, text: str, pos: int, end: int | None = None):
        pos = max(0, min(pos, len(text)))
        end = pos + 1 if end is None or end <= pos else end
        self.message = message
        self.text = text
        self.pos = pos
        self.line = text.count("\n", 0, pos) + 1
        line_start = text.rfind("\n", 0, pos) + 1
        self.column = pos - line_start + 1
        self.end_column = self.column + (end - pos)
        super().__init__(str(self))

    def __reduce__(self):  # picklable (e.g. across a Celery worker boundary)
        return (_rebuild_error, (self.message, self.text, self.pos, self.pos + self.end_column - self.column))

    def __str__(self) -> str:
        where = f"column {self.column}" if self.line == 1 else f"line {self.line}, column {self.column}"
        return f"{self.message} (at {where})"

    def to_dict(self) -> dict:
        """JSON form for the API's /rules/validate."""
        return {"message": self.message, "line": self.line, "column": self.column,
                "end_column": self.end_column, "pos": self.pos}


def _rebuild_error(message: str, text: str, pos: int, end: int) -> RuleError:
    return RuleError(message, text, pos, end)


def _describe_token(tok: Token) -> str:
    if tok.type == "$END":
        return "end of rule"
    return repr(str(tok))


def _syntax_error(text: str, e: lark.exceptions.UnexpectedInput) -> RuleError:
    if isinstance(e, lark.exceptions.UnexpectedCharacters):
        ch = text[e.pos_in_stream] if e.pos_in_stream < len(text) else ""
        return RuleError(f"unexpected character {ch!r}", text, e.pos_in_stream)
    if isinstance(e, lark.exceptions.UnexpectedToken):
        tok = e.token
        expected = sorted(e.expected - {"$END"}) + (["$END"] if "$END" in e.expected else [])
        if tok.type == "$END":
            pos, end = len(text.rstrip()), len(text.rstrip()) + 1
            msg = "the rule ends too early"
        else:
            pos, end = tok.start_pos, tok.end_pos
            msg = f"unexpected {_describe_token(tok)}"
        if set(expected) <= {"AGG", "LPAR", "NOT"} and tok.type != "$END":
            msg += ("; a rule is AGG(expression) CMP number with AGG one of COUNT, SUM, MEAN, MIN, MAX,"
                    " e.g. COUNT(action > 0) > 5")
        elif expected:
            words = [_EXPECTED_WORDS.get(x, x) for x in expected]
            msg += "; expected " + ", ".join(dict.fromkeys(words))
        return RuleError(msg, text, pos, end)
    if isinstance(e, lark.exceptions.UnexpectedEOF):
        return RuleError("the rule ends too early", text, len(text))
    return RuleError(str(e), text, getattr(e, "pos_in_stream", 0) or 0)


class _Builder:
    """Turns the lark tree into typed AST nodes, resolving names against the task's fields."""

    def __init__(self, text: str, fields: Sequence[str], actions: Sequence[str] = ()):
        self.text = text
        self.fields = tuple(fields)
        self.actions = tuple(actions)
        self.used: dict[str, None] = {}

    def err(self, msg: str, span: A.Span) -> RuleError:
        return RuleError(msg, self.text, span.pos, span.end)

    @staticmethod
    def span(node: Tree | Token) -> A.Span:
        if isinstance(node, Token):
            return A.Span(node.start_pos, node.end_pos)
        return A.Span(node.meta.start_pos, node.meta.end_pos)

    def snippet(self, span: A.Span) -> str:
        return self.text[span.pos:span.end]

    def need(self, node: A.Expr, kind: A.ValueType, context: str) -> A.Expr:
        if node.type != kind:
            what = "a condition" if node.type == "bool" else "a number"
            fix = ("; compare it, e.g. `x != 0`" if kind == "bool"
                   else "; use the condition directly, or COUNT/SUM of it")
            raise self.err(f"{context} needs {'a number' if kind == 'num' else 'a condition'}, "
                           f"but `{self.snippet(node.span)}` is {what}{fix}", node.span)
        return node

    # --- conditions (top level) ---
    def cond(self, t: Tree | Token) -> A.Cond:
        if not isinstance(t, Tree):
            raise self.err("expected a condition such as COUNT(action > 0) > 5", self.span(t))
        sp = self.span(t)
        if t.data == "condition":
            agg_tok, expr_t, cmp_tok, num_t = t.children
            expr = self.expr(expr_t)
            agg = str(agg_tok).lower()
            sign = -1.0 if len(num_t.children) == 2 else 1.0
            return A.Condition(agg, expr, _norm_cmp(str(cmp_tok)), _f32(sign * float(num_t.children[-1])), sp)
        if t.data == "rule_and":
            return A.RuleAnd(self.cond(t.children[0]), self.cond(t.children[2]), sp)
        if t.data == "rule_or":
            return A.RuleOr(self.cond(t.children[0]), self.cond(t.children[2]), sp)
        if t.data == "rule_not":
            return A.RuleNot(self.cond(t.children[1]), sp)
        raise self.err(f"internal: unexpected node {t.data}", sp)  # pragma: no cover

    # --- step expressions ---
    def expr(self, t: Tree | Token) -> A.Expr:
        sp = self.span(t)
        d = t.data
        c = t.children
        if d == "number":
            return A.Num(_f32(float(c[0])), sp)
        if d == "name":
            return self.name(c[0])
        if d in ("prev", "delta"):
            arg = self.need(self.expr(c[1]), "num", f"{d}()")
            return A.Prev(arg, sp) if d == "prev" else A.Delta(arg, sp)
        if d == "neg":
            return A.Neg(self.need(self.expr(c[1]), "num", "'-'"), sp)
        if d == "binop":
            op = str(c[1])
            left = self.need(self.expr(c[0]), "num", f"'{op}'")
            right = self.need(self.expr(c[2]), "num", f"'{op}'")
            return A.BinOp(op, left, right, sp)
        if d == "compare":
            op = _norm_cmp(str(c[1]))
            left = self.need(self.expr(c[0]), "num", f"comparison '{c[1]}'")
            right = self.need(self.expr(c[2]), "num", f"comparison '{c[1]}'")
            return A.Compare(op, left, right, sp)
        if d in ("and_", "or_"):
            word = d[:-1].upper()
            left = self.need(self.expr(c[0]), "bool", word)
            right = self.need(self.expr(c[2]), "bool", word)
            return A.BoolOp(d[:-1], left, right, sp)
        if d == "not_":
            return A.Not(self.need(self.expr(c[1]), "bool", "NOT"), sp)
        raise self.err(f"internal: unexpected node {d}", sp)  # pragma: no cover

    def name(self, tok: Token) -> A.Expr:
        sp = self.span(tok)
        name = str(tok)
        if name in self.fields:
            self.used[name] = None
            return A.Field(name, sp)
        if name.lower() == "action":
            return A.Action(sp)
        folded = [f for f in self.fields if f.lower() == name.lower()]
        if len(folded) == 1:
            self.used[folded[0]] = None
            return A.Field(folded[0], sp)
        if name in self.actions:
            return A.Num(float(self.actions.index(name)), sp)
        folded_actions = [i for i, a in enumerate(self.actions) if a.lower() == name.lower()]
        if len(folded_actions) == 1:
            return A.Num(float(folded_actions[0]), sp)
        candidates = list(self.fields) + ["action"] + [a for a in self.actions if a.isidentifier()]
        close = difflib.get_close_matches(name, candidates, n=3, cutoff=0.5)
        if not close:
            close = difflib.get_close_matches(name.lower(), [c.lower() for c in candidates], n=3, cutoff=0.5)
            close = [c for c in candidates if c.lower() in close]
        hint = (f"; did you mean {' or '.join(repr(c) for c in close)}?" if close
                else f"; known names: {', '.join(candidates)}")
        raise self.err(f"unknown name {name!r}{hint}", sp)


def _f32(x: float) -> float:
    """Numbers are rounded to float32 like the recorded features, so `MIN(y) >= 0.9` holds at y = 0.9."""
    return float(np.float32(x))


def _norm_cmp(op: str) -> str:
    return {"=": "==", "<>": "!="}.get(op, op)


@dataclass(frozen=True)
class Rule:
    """A parsed, type-checked rule. ``fields`` are the task's feature names (order = feature index)."""

    text: str
    fields: tuple[str, ...]
    ast: A.Cond
    fields_used: tuple[str, ...] = field(default=())

    @property
    def uses_action(self) -> bool:
        return "action" in _names(self.ast)

    def default_feature_index(self) -> dict[str, int]:
        return {f: i for i, f in enumerate(self.fields)}

    def evaluate(self, states: np.ndarray, actions: np.ndarray, lengths: np.ndarray,
                 feature_index: Mapping[str, int] | None = None) -> np.ndarray:
        """Whether the rule holds on each of N windows; see :func:`.evaluate.evaluate_rule`."""
        return evaluate_rule(self, states, actions, lengths, feature_index)

    def matching_steps(self, states: np.ndarray, actions: np.ndarray, window: int,
                       feature_index: Mapping[str, int] | None = None) -> np.ndarray:
        """Steps of a trajectory covered by a satisfying window; see :func:`.evaluate.matching_steps`."""
        return matching_steps(self, states, actions, window, feature_index)

    def __str__(self) -> str:
        return self.text


def _names(node: object) -> set[str]:
    out: set[str] = set()
    if isinstance(node, A.Action):
        out.add("action")
    elif isinstance(node, A.Field):
        out.add(node.name)
    for attr in ("expr", "arg", "left", "right"):
        child = getattr(node, attr, None)
        if child is not None:
            out |= _names(child)
    return out


def parse_rule(text: str, fields: Sequence[str], actions: Sequence[str] = ()) -> Rule:
    """Parse and type-check ``text`` against the task's feature names (and action names, which stand
    for their numbers); raises :class:`RuleError`."""
    return _parse_cached(text, tuple(fields), tuple(actions))


def _too_deep(text: str, pos: int, end: int | None = None) -> RuleError:
    return RuleError(f"the rule is nested too deeply: at most {MAX_RULE_DEPTH} levels of operators, "
                     "unary minus, NOT, prev/delta and AND/OR are allowed; split it into simpler "
                     "conditions", text, pos, end)


def _check_depth(text: str, tree: Tree) -> None:
    """Raise :func:`_too_deep` at the first node deeper than ``MAX_RULE_DEPTH`` (iterative walk)."""
    stack: list[tuple[Tree | Token, int]] = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        if not isinstance(node, Tree):
            continue
        if depth > MAX_RULE_DEPTH:
            meta = node.meta
            pos = getattr(meta, "start_pos", 0) if not meta.empty else 0
            raise _too_deep(text, pos, getattr(meta, "end_pos", None) if not meta.empty else None)
        stack.extend((child, depth + 1) for child in node.children)


@lru_cache(maxsize=256)
def _parse_cached(text: str, fields: tuple[str, ...], actions: tuple[str, ...] = ()) -> Rule:
    if not isinstance(text, str) or not text.strip():
        raise RuleError("the rule is empty; e.g. COUNT(action > 0) > 5", text or "", 0)
    try:
        tree = _PARSER.parse(text)
    except lark.exceptions.UnexpectedInput as e:
        raise _syntax_error(text, e) from None
    except RecursionError:
        raise _too_deep(text, 0) from None
    _check_depth(text, tree)
    try:
        b = _Builder(text, fields, actions)
        ast = b.cond(tree)
        return Rule(text=text, fields=fields, ast=ast, fields_used=tuple(b.used))
    except RecursionError:  # a deep stack already (the limit is far below Python's)
        raise _too_deep(text, 0) from None
