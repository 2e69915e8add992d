"""Helpers shared by the routers: owner-scoped lookups and ORM -> schema conversion."""
from __future__ import annotations

from typing import Annotated, Any

from fastapi import Path
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from iters.api.errors import not_found
from iters.api.schemas import (INT32_MAX, EnvOut, FeatureOut, IterationOut, MarkOut, ParamOut, RunOut,
                               SimulatedUserOut)
from iters.core.params import RunParams, describe_params
from iters.core.spec import TaskSpec
from iters.store import iterations as it_repo
from iters.store import runs as runs_repo
from iters.store.runs import PARAM_COLUMNS
from iters.store.iterations import _jsonable
from iters.store.models import Iteration, Mark, Run, TrajectoryRow, User

RunId = Annotated[int, Path(ge=1, le=INT32_MAX, description="run id")]
IterIndex = Annotated[int, Path(ge=1, le=INT32_MAX, description="iteration index (1-based)")]
ObjId = Annotated[int, Path(ge=1, le=INT32_MAX)]


def owned_run(session: Session, run_id: int, owner_id: int) -> Run:
    """The run if it exists and belongs to ``owner_id``; otherwise 404 (never reveal others' runs)."""
    run = runs_repo.get_run(session, run_id, owner_id)
    if run is None:
        raise not_found(f"run {run_id}")
    return run


def owned_iteration(session: Session, run_id: int, index: int, owner_id: int,
                    lock: bool = False) -> tuple[Run, Iteration]:
    """The run and its iteration in one query (404 unless both exist and the run is the owner's).

    ``lock=True`` takes a row lock on the iteration (``FOR UPDATE`` on PostgreSQL; SQLite write
    sessions hold the database lock already), which serialises mark changes with the submit.
    """
    stmt = (select(Run, Iteration).join(Iteration, Iteration.run_id == Run.id)
            .where(Run.id == run_id, Run.owner_id == owner_id, Iteration.index == index))
    if lock:
        stmt = stmt.with_for_update(of=Iteration).execution_options(populate_existing=True)
    row = session.execute(stmt).first()
    if row is None:
        owned_run(session, run_id, owner_id)  # 404 for the run itself, if that is what is missing
        raise not_found(f"iteration {index} of run {run_id}")
    return row[0], row[1]


def run_out(run: Run) -> RunOut:
    known = {k: v for k, v in (run.params or {}).items() if k in RunParams.model_fields}
    params = RunParams.model_validate({**{k: getattr(run, k) for k in PARAM_COLUMNS}, **known})
    return RunOut.model_validate({**{k: getattr(run, k) for k in RunOut.model_fields if k != "params"},
                                  "params": params})


def iteration_out(it: Iteration, n_marks: int | None = None, session: Session | None = None) -> IterationOut:
    if n_marks is None:
        assert session is not None
        n_marks = int(session.scalar(select(func.count()).select_from(Mark).where(Mark.iteration_id == it.id)) or 0)
    out = IterationOut.model_validate(it)
    out.n_marks = n_marks
    return out


def mark_counts(session: Session, run_id: int) -> dict[int, int]:
    """Number of marks per iteration id of a run."""
    rows = session.execute(
        select(Mark.iteration_id, func.count())
        .join(Iteration, Mark.iteration_id == Iteration.id)
        .where(Iteration.run_id == run_id)
        .group_by(Mark.iteration_id)
    ).all()
    return {int(i): int(c) for i, c in rows}


def mark_out(session: Session, mark: Mark, index: int, rank: int | None = None,
             author: str | None = None) -> MarkOut:
    if rank is None:
        rank = int(session.scalar(select(TrajectoryRow.rank).where(TrajectoryRow.id == mark.trajectory_id)) or 0)
    if author is None and mark.author_id:
        author = session.scalar(select(User.name).where(User.id == mark.author_id))
    return MarkOut(id=mark.id, iteration=index, trajectory_id=mark.trajectory_id, trajectory_rank=rank,
                   start_step=mark.start_step, end_step=mark.end_step, explanation=mark.explanation,
                   author=author, created_at=mark.created_at, updated_at=mark.updated_at,
                   status=mark.status, reason=mark.reason)


def _simulated_users(task: TaskSpec) -> list[SimulatedUserOut]:
    """The task's users; a variant is described by the first paragraph of its docstring."""
    def describe(name: str) -> str:
        if name == "default":
            return task.simulated_user_description
        doc = (task.user_variants[name].__doc__ or "").strip()
        return doc.split("\n\n")[0].replace("\n", " ")

    return [SimulatedUserOut(name=name, description=describe(name)) for name in task.user_names]


def env_out(task: TaskSpec) -> EnvOut:
    defaults: dict[str, Any] = _jsonable(dict(task.defaults))
    l_default = defaults.get("l")
    return EnvOut(
        name=task.name, title=task.title, description=task.description,
        features=[FeatureOut(name=f.name, low=float(f.low), high=float(f.high), kind=f.kind,
                             description=f.description) for f in task.features],
        actions=list(task.actions), defaults=defaults, env_kwargs=_jsonable(dict(task.env_kwargs)),
        explanation_kinds=list(task.explanation_kinds), has_true_reward=bool(task.has_true_reward),
        primary_metric=task.primary_metric, renderer=task.renderer,
        has_simulated_user=task.simulated_user is not None,
        simulated_user_description=task.simulated_user_description,
        simulated_users=_simulated_users(task),
        window_size=task.window_size(int(l_default)) if isinstance(l_default, int) else None,
        params=[ParamOut(**{**p, "default": _jsonable(p["default"])}) for p in describe_params(task)],
    )
