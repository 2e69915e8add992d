"""Send-time checks with the worker's own code: a rule mark must be one the augmentation can use, and
env kwargs must build the environment (:func:`iters.core.envs.check.env_kwargs_problem`, which the worker
runs again before a run starts). Each returns what to fix (or None); the routers answer 422.

Only numpy and gymnasium are imported here (the API process never loads the training stack).
"""
from __future__ import annotations

import logging
import math
from collections import OrderedDict
from threading import Lock
from typing import Any, Callable, NamedTuple

import numpy as np

from iters.core.envs.check import env_kwargs_problem
from iters.core.spec import TaskSpec

__all__ = ["MarkedSteps", "RuleCheckCache", "env_kwargs_problem", "marked_steps", "rule_mark_problem",
           "rule_problem"]

log = logging.getLogger("iters.api")

# The padding search in rule scope "window" draws random windows; a fixed seed makes the answer
# for one mark the same on every request.
_CHECK_SEED = 0


def _number(value: float) -> str:
    return "undefined" if math.isnan(value) else f"{value:g}"


class MarkedSteps(NamedTuple):
    """What a rule check reads of a stored trajectory: its states (T+1 × d) and actions (T)."""

    states: np.ndarray
    actions: np.ndarray


def marked_steps(task: TaskSpec, trajectory_id: int, steps: list[Any], final: dict[str, Any]) -> MarkedSteps | None:
    """The states and actions of a stored trajectory as the worker rebuilds them
    (``trajectory_from_record``); None if they cannot be rebuilt (then the worker decides)."""
    from iters.core.trajectory_record import trajectory_from_record

    try:
        traj = trajectory_from_record({"steps": steps, "final": final}, task.feature_names)
    except (TypeError, ValueError, KeyError):  # e.g. an undefined feature value
        log.warning("trajectory %s: cannot rebuild it to check a rule mark", trajectory_id, exc_info=True)
        return None
    return MarkedSteps(traj.states, traj.actions)


class RuleCheckCache:
    """Per API process: the rebuilt states and actions of recently marked trajectories (by id) and the
    window codec of each (environment, l), so that checking a rule mark does not decode the trajectory's
    JSON again. Valid forever: trajectory ids are never reused and their features and actions never
    change (only the shaping shown beside them does)."""

    def __init__(self, max_trajectories: int = 256) -> None:
        self._steps: OrderedDict[int, MarkedSteps | None] = OrderedDict()
        self._codecs: dict[tuple[str, int], Any] = {}
        self._lock = Lock()
        self.max_trajectories = max_trajectories

    def steps(self, trajectory_id: int, load: Callable[[], MarkedSteps | None]) -> MarkedSteps | None:
        """The trajectory's steps, from ``load`` the first time (what ``load`` raises is not cached)."""
        with self._lock:
            if trajectory_id in self._steps:
                self._steps.move_to_end(trajectory_id)
                return self._steps[trajectory_id]
        value = load()
        with self._lock:
            self._steps[trajectory_id] = value
            while len(self._steps) > self.max_trajectories:
                self._steps.popitem(last=False)
        return value

    def codec(self, task: TaskSpec, l: int) -> Any:  # noqa: E741
        """The WindowCodec of ``task`` at mark length ``l`` (built once)."""
        from iters.core.encoding import WindowCodec

        key = (task.name, int(l))
        with self._lock:
            codec = self._codecs.get(key)
        if codec is None:
            codec = WindowCodec(task, l)
            with self._lock:
                self._codecs[key] = codec
        return codec


def rule_mark_problem(task: TaskSpec, l: int, trajectory_id: int, steps: list[Any], final: dict[str, Any],  # noqa: E741
                      start: int, end: int, rule_text: str, rule_scope: str | None = None) -> str | None:
    """Why the worker could not learn from a rule mark on steps start..end of a stored trajectory.

    Runs :func:`iters.core.augment.check_mark` on the trajectory rebuilt as the worker rebuilds it
    (``trajectory_from_record``), in the run's rule scope (None: the environment's).
    """
    from iters.core.encoding import WindowCodec

    marked = marked_steps(task, trajectory_id, steps, final)
    if marked is None:
        return None
    return rule_problem(task, WindowCodec(task, l), marked, trajectory_id, start, end, rule_text, rule_scope)


def rule_problem(task: TaskSpec, codec: Any, traj: MarkedSteps, trajectory_id: int, start: int, end: int,
                 rule_text: str, rule_scope: str | None = None) -> str | None:
    """:func:`rule_mark_problem` on a trajectory already rebuilt (``marked_steps``) with its ``codec``."""
    from iters.core.augment import MarkRejected, check_mark
    from iters.core.explanations import RuleExplanation
    from iters.core.rules import RuleError, parse_rule
    from iters.core.rules.evaluate import condition_values

    l = codec.l  # noqa: E741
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
