"""A rule explanation evaluated on encoded windows (numpy), for augmentation and Algorithm 1 alike.

Rule scope: ``"marked"`` - over a window's first L steps, the steps the user marked; ``"window"`` -
over all l step slots, random padding included (what the reference implementation does).
"""
from __future__ import annotations

import numpy as np

from .encoding import WindowCodec
from .explanations import RuleExplanation
from .rules import Rule, parse_rule

RULE_SCOPES = ("marked", "window")


def check_scope(scope: str, name: str = "rule scope") -> str:
    """``scope`` itself, or ValueError naming ``name`` and the scopes there are."""
    if scope not in RULE_SCOPES:
        raise ValueError(f"{name} must be one of {', '.join(RULE_SCOPES)}, not {scope!r}")
    return scope


def rule_of(explanation: RuleExplanation, codec: WindowCodec) -> Rule:
    """The explanation's rule parsed against the task's feature and action names (cached by the parser)."""
    return parse_rule(explanation.rule, codec.feature_names, codec.action_names)


def windows_satisfy(rule: Rule, windows: np.ndarray, codec: WindowCodec, scope: str = "marked") -> np.ndarray:
    """Whether the rule holds on each encoded window, bool (N,): over its first L steps (``"marked"``)
    or over all l step slots, padding included (``"window"``)."""
    check_scope(scope)
    states, actions, lengths = codec.decode(windows)
    if scope == "window":
        lengths = np.full_like(lengths, codec.l)
    return rule.evaluate(states, actions, lengths, codec.feature_index)
