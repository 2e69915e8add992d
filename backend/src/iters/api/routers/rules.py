"""``POST /rules/validate``: parse a rule with positioned errors; list the steps of a trajectory it matches."""
from __future__ import annotations

import numpy as np
from fastapi import APIRouter
from sqlalchemy import select

from iters.api.deps import ReadSession, State, UserDep
from iters.api.errors import conflict, invalid, not_found, responses
from iters.api.routers.common import owned_run
from iters.api.schemas import ErrorLocation, RuleValidateIn, RuleValidateOut
from iters.store.models import Iteration, Run, TrajectoryRow

router = APIRouter(tags=["rules"])


@router.post("/rules/validate", response_model=RuleValidateOut, responses=responses(409))
def validate_rule(body: RuleValidateIn, state: State, session: ReadSession, user: UserDep) -> RuleValidateOut:
    """``valid`` with the error and its position, or a sentence of what the rule matches and the steps
    of ``trajectory_id`` it matches.

    The environment comes from ``env``, from ``run_id`` or from the trajectory's run (an ``env`` that is not
    that run's is a 409). Matching uses windows of the run's l steps (the longest mark), as the marking UI
    highlights them.
    """
    from iters.core.rules import RuleError, parse_rule
    from iters.core.rules.describe import describe_rule

    run = None
    traj = None
    if body.trajectory_id is not None:
        # One owner-scoped query: another user's trajectory is as "not found" as a missing one.
        row = session.execute(
            select(TrajectoryRow, Run).join(Iteration, TrajectoryRow.iteration_id == Iteration.id)
            .join(Run, Iteration.run_id == Run.id)
            .where(TrajectoryRow.id == body.trajectory_id, Run.owner_id == user.id)
        ).first()
        if row is None:
            raise not_found(f"trajectory {body.trajectory_id}")
        traj, run = row[0], row[1]
        if body.run_id is not None and body.run_id != run.id:  # no such trajectory in that run
            raise not_found(f"trajectory {traj.id} in run {body.run_id}")
    elif body.run_id is not None:
        run = owned_run(session, body.run_id, user.id)
    env_name = body.env if body.env is not None else (run.env if run is not None else None)
    if env_name is None:
        raise invalid("give env (an environment name), run_id or trajectory_id", field="env")
    task = state.catalog.get_task(env_name)
    if task is None:
        known = ", ".join(sorted(t.name for t in state.catalog.list_tasks())) or "none"
        raise invalid(f"unknown environment {env_name!r}; choose one of: {known}", field="env")
    if run is not None and body.env is not None and body.env != run.env:  # a valid body the run refuses
        raise conflict(f"run {run.id} uses environment {run.env!r}, not {body.env!r}: leave env out (the run "
                       f"gives it) or send {run.env!r}", field="env")
    fields = [*task.feature_names, "action"]
    try:
        rule = parse_rule(body.rule, task.feature_names, task.actions)
    except RuleError as exc:
        return RuleValidateOut(valid=False, error=exc.message,
                               location=ErrorLocation(line=exc.line, column=exc.column, pos=exc.pos),
                               fields=fields)
    matching = None
    if traj is not None and run is not None:
        steps = traj.steps or []
        names = task.feature_names
        states = np.array([[float(s["features"].get(n, 0.0)) for n in names] for s in steps],
                          dtype=np.float64).reshape(len(steps), len(names))
        actions = np.array([int(s["action"]) for s in steps], dtype=np.int64)
        mask = rule.matching_steps(states, actions, run.l) if len(steps) else np.zeros(0, bool)
        matching = [int(t) for t in np.flatnonzero(mask)]
    window = run.l if run is not None else task.defaults.get("l")
    description = describe_rule(rule, task.actions, window if isinstance(window, int) else None)
    return RuleValidateOut(valid=True, fields=fields, matching_steps=matching, description=description)
