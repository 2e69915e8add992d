"""A run directory up to iteration i, for a branch of the run (fork or revert); no torch.

A branch at iteration i starts where i awaits feedback: the agent of chunk i (model + replay buffer, so
its next chunk trains on as the parent's would have), the summary of i, B/M and R_s as they were after
the feedback of i - 1, and every cached result of the iterations before. What i's own feedback wrote
(``feedback/iter_i``) and anything after i stay with the parent. See :mod:`iters.core.loop` for the layout.

Files are shared by hard link and copied only where linking is impossible (another file system). That is
a safe copy-on-write: every file of the layout is written by a new file replacing the old one
(``os.replace``) and never changed in place, and pruning unlinks a name, so nothing one branch writes or
removes can change another's files. ``config.json`` holds the run's own work directory and is rewritten.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from iters.core.atomic import atomic_write

__all__ = ["BranchUnavailable", "branch_problem", "copy_run_dir", "retarget_config"]


class BranchUnavailable(Exception):
    """The files a branch at this iteration needs are not there; ``str(exc)`` says why and what to do."""


def _needed(wd: Path, i: int) -> dict[Path, str]:
    ckpt = wd / "ckpt" / f"iter_{i}"
    return {
        ckpt / "meta.json": f"iteration {i} has no finished checkpoint yet",
        ckpt / "model.zip": f"iteration {i}'s agent is not in the run directory (a run archive without it?)",
        ckpt / "replay_buffer.pkl": (f"iteration {i}'s replay buffer was pruned (a run keeps those of its "
                                     "latest two chunks), so its agent cannot train on from there"),
        wd / "feedback" / f"iter_{i - 1}" / "buffer.npz": (
            f"the feedback buffer from before iteration {i}'s feedback was pruned (a run keeps those of its "
            "latest two iterations)"),
        wd / "summary" / f"iter_{i}.pkl": f"iteration {i} has no summary yet",
    }


def branch_problem(wd: Path, i: int) -> str | None:
    """Why a branch of the run in ``wd`` at iteration ``i`` cannot be made now, or None."""
    if i < 1:
        return "iterations start at 1"
    for path, why in _needed(Path(wd), i).items():
        if not path.is_file():
            return why
    return None


def _kept(rel: Path, i: int) -> bool:
    """The files of iterations up to i that a branch at i takes (i's own feedback is not one)."""
    parts = rel.parts
    if any(p.startswith(".") for p in parts):  # temporary files, the run lock
        return False
    if len(parts) == 1:
        return parts[0] == "config.json"
    stem = Path(parts[1]).stem
    if not stem.startswith("iter_") or not stem[5:].isdigit():
        return False
    j = int(stem[5:])
    if parts[0] in ("ckpt", "summary", "eval"):
        return j <= i
    if parts[0] == "feedback":
        return j < i
    return False


def retarget_config(wd: Path) -> None:
    """Point ``wd/config.json`` (if any) at ``wd``: a branch's directory, or a run's moved to a branch's."""
    path = Path(wd) / "config.json"
    if path.is_file():
        cfg = json.loads(path.read_text())
        cfg["workdir"] = str(wd)
        atomic_write(path, json.dumps(cfg, indent=1))


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:  # another file system, or links not allowed: a real copy
        shutil.copy2(src, dst)


def copy_run_dir(src: Path, dst: Path, i: int) -> list[Path]:
    """Give ``dst`` (new, empty) the files of ``src`` up to iteration ``i``; their paths relative to it.

    Raises :class:`BranchUnavailable` (``dst`` untouched) when a needed file is missing.
    """
    src, dst = Path(src), Path(dst)
    problem = branch_problem(src, i)
    if problem is not None:
        raise BranchUnavailable(problem)
    if dst.exists() and any(dst.iterdir()):
        raise FileExistsError(f"{dst} is not empty")
    copied: list[Path] = []
    try:
        for path in sorted(src.rglob("*")):
            rel = path.relative_to(src)
            if path.is_file() and not path.is_symlink() and _kept(rel, i):
                if rel == Path("config.json"):
                    dst.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(path, dst / rel)
                    retarget_config(dst)
                else:
                    _link_or_copy(path, dst / rel)
                copied.append(rel)
        problem = branch_problem(dst, i)  # e.g. pruned by the parent's worker while we linked
        if problem is not None:
            raise BranchUnavailable(problem)
    except BaseException:
        shutil.rmtree(dst, ignore_errors=True)
        raise
    return copied
