"""What a person takes home: an iteration's files (the agent, R_s and its layout, B/M), the run's TensorBoard
event files, and its feedback as a Parquet dataset.

Names come from a fixed allow-list (:data:`iters.core.artifacts.ITERATION_ARTIFACTS`); a name that is
not on it, a file the worker has not written (or has pruned) and a path outside the artifacts directory
all answer the same 404. Files are streamed from an open handle, so a file the worker replaces or prunes
while it is sent is still sent whole.
"""
from __future__ import annotations

import io
import os
import tarfile
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, BinaryIO

from fastapi import APIRouter, Response
from fastapi import Path as PathParam
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, Field
from sqlalchemy import select

from iters.api import dataset
from iters.api.deps import ReadSession, State, UserDep
from iters.api.errors import not_found, responses
from iters.api.routers.common import IterIndex, RunId, owned_iteration, owned_run, run_out
from iters.core.artifacts import ITERATION_ARTIFACTS, TENSORBOARD_DIR, iteration_artifact_path
from iters.core.run_dir import RunDir
from iters.store import marks as marks_repo
from iters.store.models import TrajectoryRow

router = APIRouter(tags=["artifacts"])
CHUNK = 1 << 20
ArtifactName = Annotated[str, PathParam(max_length=64, description="one of the names GET …/artifacts lists")]


class ArtifactOut(BaseModel):
    name: str = Field(description="the name to download it by")
    size: int = Field(description="bytes")
    media_type: str
    description: str
    source_iteration: int = Field(description="the iteration that wrote it (R_s: the latest one with marks)")


class ArtifactList(BaseModel):
    items: list[ArtifactOut]


def _existing(artifacts_dir: Path, run_id: int, index: int, name: str) -> Path | None:
    """The artifact's file if it exists inside ``artifacts_dir`` (symlinks resolved), else None."""
    path = iteration_artifact_path(RunDir.of(artifacts_dir, run_id), index, name)
    if path is None:
        return None
    try:
        real, root = path.resolve(), artifacts_dir.resolve()
        return real if real.is_file() and root in real.parents else None
    except (OSError, ValueError):
        return None


def _source_iteration(path: Path) -> int:
    return int(next(p.name for p in path.parents if p.name.startswith("iter_")).split("_")[1])


@router.get("/runs/{run_id}/iterations/{index}/artifacts", response_model=ArtifactList, responses=responses())
def list_artifacts(run_id: RunId, index: IterIndex, state: State, session: ReadSession,
                   user: UserDep) -> ArtifactList:
    """The iteration's downloadable files that exist now, with their sizes (older feedback buffers are
    pruned as a run goes on; R_s and its layout appear once an iteration had marks)."""
    owned_iteration(session, run_id, index, user.id)
    items = []
    for art in ITERATION_ARTIFACTS.values():
        path = _existing(Path(state.settings.artifacts_dir), run_id, index, art.name)
        if path is not None:
            items.append(ArtifactOut(name=art.name, size=path.stat().st_size, media_type=art.media_type,
                                     description=art.description, source_iteration=_source_iteration(path)))
    return ArtifactList(items=items)


def _stream(f: BinaryIO) -> Iterator[bytes]:
    try:
        while chunk := f.read(CHUNK):
            yield chunk
    finally:
        f.close()


@router.get(
    "/runs/{run_id}/iterations/{index}/artifacts/{name}",
    response_class=StreamingResponse,
    responses={**responses(), 200: {"content": {"application/octet-stream": {}},
                                    "description": "the file, streamed"}},
)
def download_artifact(run_id: RunId, index: IterIndex, name: ArtifactName, state: State, session: ReadSession,
                      user: UserDep) -> StreamingResponse:
    """One file of the iteration by its name (``model.zip``: ``stable_baselines3.DQN.load``;
    ``reward_model.pt`` + ``reward_model.json``: R_s and its window layout; ``feedback_buffer.npz``: B/M)."""
    owned_iteration(session, run_id, index, user.id)
    missing = not_found(f"artifact {name!r} of iteration {index} of run {run_id}")
    path = _existing(Path(state.settings.artifacts_dir), run_id, index, name)
    if path is None:
        raise missing
    try:
        f = path.open("rb")
    except OSError:  # pruned between the check and the open
        raise missing from None
    size = os.fstat(f.fileno()).st_size
    filename = f"run-{run_id}-iteration-{index}-{name}"
    return StreamingResponse(_stream(f), media_type=ITERATION_ARTIFACTS[name].media_type, headers={
        "Content-Length": str(size), "Content-Disposition": f'attachment; filename="{filename}"'})


def _inside(path: Path, root: Path) -> bool:
    try:
        real = path.resolve()
        return real.is_file() and root in real.parents
    except (OSError, ValueError):
        return False


@router.get("/runs/{run_id}/tensorboard", response_class=Response,
            responses={**responses(), 200: {"content": {"application/gzip": {}},
                                            "description": "tar.gz of the run's tensorboard/ directory"}})
def download_tensorboard(run_id: RunId, state: State, session: ReadSession, user: UserDep) -> Response:
    """The run's TensorBoard event files as a tar.gz (``dqn/``: SB3's training logs by transition; ``iters/``:
    evaluation, marks and R_s fit per iteration). Unpack and open with ``tensorboard --logdir``."""
    owned_run(session, run_id, user.id)
    root = Path(state.settings.artifacts_dir).resolve()
    tb = RunDir.of(root, run_id).root / TENSORBOARD_DIR
    files = sorted(p for p in tb.rglob("*") if _inside(p, root)) if tb.is_dir() else []
    if not files:
        raise not_found(f"TensorBoard logs of run {run_id}")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for p in files:
            try:
                tar.add(p.resolve(), arcname=f"run-{run_id}-tensorboard/{p.relative_to(tb).as_posix()}")
            except OSError:  # removed while packing (the run was deleted)
                continue
    return Response(buf.getvalue(), media_type="application/gzip",
                    headers={"Content-Disposition": f'attachment; filename="run-{run_id}-tensorboard.tar.gz"'})


@router.get("/runs/{run_id}/export/dataset", response_class=Response,
            responses={**responses(), 200: {"content": {dataset.MEDIA_TYPE: {}},
                                            "description": "Parquet: one row per mark"}})
def export_dataset(run_id: RunId, state: State, session: ReadSession, user: UserDep) -> Response:
    """The run's feedback as a Parquet dataset: one row per mark with its explanation, the marked steps
    (states and actions) and the whole trajectory they came from (columns: docs/artifacts.md)."""
    run = owned_run(session, run_id, user.id)
    params = run_out(run).params
    marks = marks_repo.authored_marks_of_run(session, run.id)
    ids = {m.trajectory_id for m, *_ in marks}
    trajs = {t.id: t for t in session.scalars(select(TrajectoryRow).where(TrajectoryRow.id.in_(ids)))} if ids else {}
    task = state.catalog.get_task(params.env)
    if task is not None:
        names, actions = list(task.feature_names), list(task.actions)
    else:  # an environment this API no longer has: the names the stored steps carry
        first = next((t.steps[0] for t in trajs.values() if t.steps), {})
        names, actions = list((first.get("features") or {})), []
    table = dataset.feedback_table(run.id, params.env, names, actions, marks, trajs, params.model_dump(mode="json"))
    return Response(dataset.parquet_bytes(table), media_type=dataset.MEDIA_TYPE,
                    headers={"Content-Disposition": f'attachment; filename="run-{run.id}-feedback.parquet"'})
