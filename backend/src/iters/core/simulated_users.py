"""The paper's three scripted users (Table 1): summary trajectories → marks.

Trajectories arrive ranked (best first, as the summary orders them). Marks use inclusive
``start``/``end`` indices into a trajectory's actions; step t goes from state t to state t+1.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from iters.core.explanations import ActionExplanation, FeatureExplanation, RuleExplanation
from iters.core.metrics import lane_change_flags, window_counts
from iters.core.spec import MarkSpec, Trajectory

GRID_TURN = 1
GRID_TURNS = 4
INVENTORY_WEEK = 7
INVENTORY_MAX_ORDERS = 5
INVENTORY_RULE = "COUNT(action > 0) > 5"
HIGHWAY_WINDOW = 5
HIGHWAY_MIN_CHANGES = 3
HIGHWAY_Y_INDEX = 2  # ego state = (presence, x, y, vx, vy)


def _check_l(l: int, need: int, who: str) -> None:
    if l < need:
        raise ValueError(f"{who} marks {need}-step windows, but l={l} < {need}")


def _reached_goal(traj: Trajectory) -> bool:
    s = np.asarray(traj.states)
    return bool(s.shape[0] > 0 and s[-1, 0] == s[-1, 2] and s[-1, 1] == s[-1, 3])


def gridworld_user(trajectories: Sequence[Trajectory], l: int) -> list[MarkSpec]:
    """If no trajectory reaches the goal, mark the first 4 consecutive turns of the best-ranked one that has them."""
    _check_l(l, GRID_TURNS, "the GridWorld user")
    if any(_reached_goal(t) for t in trajectories):
        return []
    for i, traj in enumerate(trajectories):
        counts = window_counts(np.asarray(traj.actions) == GRID_TURN, GRID_TURNS)
        if traj.length < GRID_TURNS:
            continue
        hits = np.flatnonzero(counts == GRID_TURNS)
        if hits.size:
            s = int(hits[0])
            return [MarkSpec(i, s, s + GRID_TURNS - 1, ActionExplanation())]
    return []


def inventory_user(trajectories: Sequence[Trajectory], l: int, inspect: str = "best") -> list[MarkSpec]:
    """Mark the first 7-day window with more than 5 orders, rule explanation ``COUNT(action > 0) > 5``.

    ``inspect="best"`` (the default) looks at the best-ranked summary trajectory only: that is the user
    the published figures come from (the reference code sets its window indices once, before its loop
    over the summary; all episodes have the same length, so no window of a later one is ever checked).
    ``inspect="summary"`` looks through all of them, best-ranked first: a stricter user who marks
    whenever any of the m trajectories shown orders too often.
    """
    _check_l(l, INVENTORY_WEEK, "the inventory user")
    if inspect not in ("best", "summary"):
        raise ValueError(f"inspect must be 'best' or 'summary', not {inspect!r}")
    for i, traj in enumerate(trajectories[:1] if inspect == "best" else trajectories):
        if traj.length < INVENTORY_WEEK:
            continue
        counts = window_counts(np.asarray(traj.actions) > 0, INVENTORY_WEEK)
        hits = np.flatnonzero(counts > INVENTORY_MAX_ORDERS)
        if hits.size:
            s = int(hits[0])
            return [MarkSpec(i, s, s + INVENTORY_WEEK - 1, RuleExplanation(INVENTORY_RULE))]
    return []


def inventory_user_summary(trajectories: Sequence[Trajectory], l: int) -> list[MarkSpec]:
    """The stricter inventory user: the first violating week in any summary trajectory (best-ranked first)."""
    return inventory_user(trajectories, l, inspect="summary")


def highway_user(trajectories: Sequence[Trajectory], l: int) -> list[MarkSpec]:
    """Mark every 5-step window with ≥ 3 lane changes (greedy left to right, non-overlapping), feature ``y``."""
    _check_l(l, HIGHWAY_WINDOW, "the highway user")
    marks: list[MarkSpec] = []
    for i, traj in enumerate(trajectories):
        flags = lane_change_flags(np.asarray(traj.states)[:, HIGHWAY_Y_INDEX])
        T = flags.shape[0]
        w = min(HIGHWAY_WINDOW, T)
        if T == 0:
            continue
        counts = window_counts(flags, w)  # counts[s] = changes in steps s..s+w-1
        s = 0
        while s < counts.shape[0]:
            if counts[s] >= HIGHWAY_MIN_CHANGES:
                marks.append(MarkSpec(i, s, s + w - 1, FeatureExplanation(("y",))))
                s += w
            else:
                s += 1
    return marks


USERS = {"gridworld": gridworld_user, "inventory": inventory_user, "highway": highway_user}
