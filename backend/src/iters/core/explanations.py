"""The three explanation kinds a user attaches to a marked step range (paper §3.1)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Union


@dataclass(frozen=True)
class FeatureExplanation:
    """The named state features, at every marked step, are why the behaviour is unwanted."""

    features: tuple[str, ...]
    kind: str = "feature"


@dataclass(frozen=True)
class ActionExplanation:
    """The actions taken along the marked steps are why the behaviour is unwanted."""

    kind: str = "action"


@dataclass(frozen=True)
class RuleExplanation:
    """A rule in the rule language (e.g. ``COUNT(action > 0) > 5``) that the marked steps satisfy."""

    rule: str
    kind: str = "rule"


Explanation = Union[FeatureExplanation, ActionExplanation, RuleExplanation]


def explanation_to_dict(e: Explanation) -> dict[str, Any]:
    """JSON form used by the store, the API and the worker."""
    if isinstance(e, FeatureExplanation):
        return {"kind": "feature", "features": list(e.features)}
    if isinstance(e, ActionExplanation):
        return {"kind": "action"}
    if isinstance(e, RuleExplanation):
        return {"kind": "rule", "rule": e.rule}
    raise TypeError(f"not an explanation: {e!r}")


def explanation_from_dict(d: dict[str, Any]) -> Explanation:
    """Inverse of :func:`explanation_to_dict`; raises ``ValueError`` on a malformed dict."""
    kind = d.get("kind")
    if kind == "feature":
        feats = d.get("features") or []
        if isinstance(feats, str):
            feats = [feats]
        if not feats:
            raise ValueError("a feature explanation needs at least one feature name")
        return FeatureExplanation(tuple(str(f) for f in feats))
    if kind == "action":
        return ActionExplanation()
    if kind == "rule":
        rule = d.get("rule")
        if not isinstance(rule, str) or not rule.strip():
            raise ValueError("a rule explanation needs a non-empty 'rule'")
        return RuleExplanation(rule)
    raise ValueError(f"unknown explanation kind {kind!r}; expected 'feature', 'action' or 'rule'")
