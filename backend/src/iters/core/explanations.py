"""The three explanation kinds a user attaches to a marked step range (paper §3.1), and the mark itself.

Defined once for every layer: pydantic dataclasses, so the core builds and matches them as plain frozen
dataclasses, the API validates request bodies with them and publishes them in its OpenAPI schema (a union
told apart by ``kind``), and the store keeps their JSON form (:func:`explanation_to_dict`).
"""
from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from annotated_types import Ge, Le
from pydantic import ConfigDict, Field, Strict, TypeAdapter
from pydantic.dataclasses import dataclass

from .text import SafeStr



def _kind_required(schema: dict[str, Any]) -> None:
    """``kind`` has a default for the core's constructors, but every JSON form carries it: the schema says
    so, and typed clients get a union they can tell apart by ``kind``."""
    schema["required"] = [*schema.get("required", []), "kind"]


# A request says "action", not a look-alike: strict scalars, no unknown keys.
_CONFIG = ConfigDict(extra="forbid", json_schema_extra=_kind_required)
FeatureName = Annotated[SafeStr, Strict()]
MAX_STEP = 1_000_000
Step = Annotated[int, Ge(0), Le(MAX_STEP)]


@dataclass(frozen=True, config=_CONFIG)
class FeatureExplanation:
    """The named state features, at every marked step, are why the behaviour is unwanted."""

    features: Annotated[tuple[FeatureName, ...], Field(min_length=1, max_length=64)]
    kind: Literal["feature"] = "feature"


@dataclass(frozen=True, config=_CONFIG)
class ActionExplanation:
    """The actions taken along the marked steps are why the behaviour is unwanted."""

    kind: Literal["action"] = "action"


@dataclass(frozen=True, config=_CONFIG)
class RuleExplanation:
    """A rule in the rule language (e.g. ``COUNT(action > 0) > 5``) that the marked steps satisfy."""

    rule: Annotated[SafeStr, Strict(), Field(min_length=1, max_length=2000)]
    kind: Literal["rule"] = "rule"


Explanation = Annotated[Union[FeatureExplanation, ActionExplanation, RuleExplanation], Field(discriminator="kind")]
EXPLANATION = TypeAdapter(Explanation)


@dataclass(frozen=True, config=_CONFIG)
class MarkSpec:
    """A mark on the summary: ``trajectory`` is its rank (0 = best), steps ``start_step..end_step``
    inclusive, and why. What a simulated user returns and what the worker hands to the loop."""

    trajectory: Annotated[int, Ge(0)]
    start_step: Step
    end_step: Step
    explanation: Explanation


def explanation_to_dict(e: Explanation) -> dict[str, Any]:
    """JSON form used by the store, the API and the worker."""
    return EXPLANATION.dump_python(e, mode="json")


def explanation_from_dict(d: dict[str, Any]) -> Explanation:
    """Inverse of :func:`explanation_to_dict`; raises ``ValueError`` (a pydantic ValidationError) on a
    malformed dict."""
    return EXPLANATION.validate_python(d)
