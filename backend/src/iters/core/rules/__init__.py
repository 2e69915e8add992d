"""The ITERS rule language (DESIGN §5): ``parse_rule(text, fields) -> Rule``, vectorised evaluation.

Example: ``parse_rule("COUNT(action > 0) > 5", ["stock"]).evaluate(states, actions, lengths)``.
"""
from .parser import AGGREGATES, Rule, RuleError, parse_rule

__all__ = ["AGGREGATES", "Rule", "RuleError", "parse_rule"]
