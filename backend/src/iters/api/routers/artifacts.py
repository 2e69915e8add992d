"""Artifacts: the files of an iteration a person can take home (the agent, R_s and its layout, B/M).

Names come from a fixed allow-list (:data:`iters.core.artifacts.ITERATION_ARTIFACTS`); a name that is
not on it, a file the worker has not written (or has pruned) and a path outside the artifacts directory
all answer the same 404. Files are streamed from an open handle, so a file the worker replaces or prunes
while it is sent is still sent whole.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, BinaryIO

from fastapi import APIRouter
from fastapi import Path as PathParam
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, Field

from iters.api.deps import ReadSession, State, UserDep
from iters.api.errors import not_found, responses
from iters.api.routers.common import IterIndex, RunId, owned_iteration
from iters.core.artifacts import ITERATION_ARTIFACTS, iteration_artifact_path
from iters.core.run_dir import RunDir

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
