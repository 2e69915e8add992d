"""A mark bound to the trajectory it is on: what :func:`iters.core.loop.apply_feedback` learns from.

:class:`~iters.core.explanations.MarkSpec` names its trajectory by rank in the summary; :func:`marks_on`
resolves the rank against the summary once, in the core, for the CLI loop and the worker alike.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

from .explanations import Explanation, MarkSpec
from .spec import Trajectory


class Mark(NamedTuple):
    """A marked inclusive step range ``start_step..end_step`` of ``trajectory``, with its explanation."""

    trajectory: Trajectory
    start_step: int
    end_step: int
    explanation: Explanation


def marks_on(trajectories: Sequence[Trajectory], specs: Sequence[MarkSpec]) -> list[Mark]:
    """Each spec on the summary trajectory of its rank."""
    return [Mark(trajectories[m.trajectory], m.start_step, m.end_step, m.explanation) for m in specs]
