"""Send-time checks with the worker's own code: a rule mark must be one the augmentation can use, and
env kwargs must build the environment (:func:`iters.core.envs.check.env_kwargs_problem`, which the worker
runs again before a run starts). Each returns what to fix (or None); the routers answer 422.

Only numpy and gymnasium are imported here (the API process never loads the training stack).
"""
from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from iters.core.envs.check import env_kwargs_problem
from iters.core.spec import TaskSpec

__all__ = ["rule_mark_problem", "env_kwargs_problem"]

log = logging.getLogger("iters.api")

# The padding search in rule scope "window" draws random windows; a fixed seed makes the answer
# for one mark the same on every request.
_CHECK_SEED = 0


def _number(value: float) -> str:
    return "undefined" if math.isnan(value) else f"{value:g}"


def rule_mark_problem(task: TaskSpec, l: int, trajectory_id: int, steps: list[Any], final: dict[str, Any],  # noqa: E741
                      start: int, end: int, rule_text: str, rule_scope: str | None = None) -> str | None:
    """Why the worker could not learn from a rule mark on steps start..end of a stored trajectory.

    Runs :func:`iters.core.augment.check_mark` on the trajectory rebuilt as the worker rebuilds it
    (``trajectory_from_record``), in the run's rule scope (None: the environment's).
    """
    from iters.core.trajectory_record import trajectory_from_record
    from iters.core.augment import MarkRejected, check_mark
    from iters.core.encoding import WindowCodec
    from iters.core.explanations import RuleExplanation
    from iters.core.rules import RuleError, parse_rule
    from iters.core.rules.evaluate import condition_values

    try:
        traj = trajectory_from_record({"steps": steps, "final": final}, task.feature_names)
    except (TypeError, ValueError, KeyError):  # e.g. an undefined feature value: the worker decides
        log.warning("trajectory %s: cannot rebuild it to check a rule mark", trajectory_id, exc_info=True)
        return None
    codec = WindowCodec(task, l)
    scope = rule_scope or str(task.defaults.get("rule_scope", "marked"))
    try:
        check_mark(traj.states, traj.actions, start, end, RuleExplanation(rule_text), codec,
                   np.random.default_rng(_CHECK_SEED), rule_scope=scope)
        return None
    except RuleError as exc:
        return f"the rule does not parse: {exc}"
    except MarkRejected as exc:
        reason = exc.reason
    rule = parse_rule(rule_text, task.feature_names, task.actions)
    where = f"steps {start}–{end}" if end > start else f"step {start}"
    seg_states, seg_actions = traj.states[start:end + 1], traj.actions[start:end + 1]
    holds = bool(rule.evaluate(seg_states[None], seg_actions[None], np.array([end - start + 1]),
                               codec.feature_index)[0])
    if not holds:
        values = " and ".join(f"{text} = {_number(v)}"
                              for text, v in condition_values(rule, seg_states, seg_actions, codec.feature_index))
        return (f"the rule `{rule_text}` does not hold on {where} of trajectory {trajectory_id}: there {values}. "
                "A rule explanation must hold on the marked steps: mark steps where it holds "
                "(POST /rules/validate with this trajectory_id lists them) or change the rule")
    if scope == "window" and end - start + 1 < l:
        return (f"the rule `{rule_text}` holds on {where}, but this run reads rules over whole windows "
                f"of l={l} steps and no window that starts with these steps makes it hold: mark {l} "
                "consecutive steps where it holds, or change the rule")
    return reason
