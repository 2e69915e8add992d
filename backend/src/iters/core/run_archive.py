"""Pack a headless run directory into one small archive that resumes on another machine, and unpack it.

A run resumes from what its directory holds (loop.py), but the directory is large mostly because every
chunk keeps its DQN (``model.zip``, 1.1 MB for a 256×256 net, barely compressible). Chunks before the
latest complete one are never loaded again: their summaries, evaluations and feedback results are cached
beside them. The archive keeps every file except those models and replay buffers, plus the latest
checkpoint whole, so ``run_iters`` continues at the next chunk exactly as it would have in place (each
chunk reloads its predecessor from disk and SB3 reseeds its generators on load, so nothing lives only in
the process).

    iters run-archive pack runs/reproduce/<tag> seed2.tar.xz
    iters run-archive unpack seed2.tar.xz runs/reproduce/<tag>

A baseline's cache directory (``artifacts/baselines/<kind>-<env>-s<seed>-<hash>``, see baselines.py) packs
the same way: its curve, its checkpoint whole and the policy of its last chunk (what ``b0_policy = m_env``
loads), without the earlier chunks' policies; unpacked into the same path under another machine's
``--artifacts``, ``iters reproduce`` trains it on from that chunk.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import tarfile
from pathlib import Path
from typing import Any

from iters.core.atomic import atomic_path

__all__ = ["latest_checkpoint", "pack_run", "unpack_run", "register"]

_CKPT = re.compile(r"^ckpt/iter_(\d+)/(model\.zip|replay_buffer\.pkl)$")


def latest_checkpoint(workdir: str | Path) -> int | None:
    """The last chunk whose checkpoint can be trained on (model, replay buffer and meta all present)."""
    from iters.core.training import checkpoint_complete

    done = [int(p.name.split("_")[1]) for p in Path(workdir).glob("ckpt/iter_*")
            if checkpoint_complete(p) and (p / "replay_buffer.pkl").exists()]
    return max(done) if done else None


def _members(wd: Path, keep_ckpt: int | None) -> list[Path]:
    files = []
    for p in sorted(wd.rglob("*")):
        rel = p.relative_to(wd).as_posix()
        if not p.is_file() or any(part.startswith(".") for part in Path(rel).parts):
            continue  # .lock and the hidden tmp dirs of interrupted atomic writes
        m = _CKPT.match(rel)
        if m and int(m.group(1)) != keep_ckpt:
            continue
        files.append(p)
    return files


def _baseline_chunks(d: Path) -> int:
    return len(json.loads((d / "curve.json").read_text()))


def _baseline_members(d: Path) -> tuple[int | None, list[Path]]:
    from iters.core.training import checkpoint_complete

    ck = d / "checkpoint"
    keep = int(json.loads((ck / "meta.json").read_text()).get("iteration", 0)) if checkpoint_complete(ck) else None
    files = [d / "curve.json"] + ([p for p in sorted(ck.rglob("*")) if p.is_file()] if keep else [])
    last = d / f"model_{_baseline_chunks(d)}.zip"
    return keep, files + ([last] if last.is_file() else [])


def pack_run(workdir: str | Path, archive: str | Path) -> dict[str, Any]:
    """Write ``archive`` (.tar.xz) from a stopped run directory or baseline cache directory; returns what
    went in."""
    from iters.core.loop import run_dir_lock

    wd = Path(workdir)
    archive = Path(archive)

    def write(files: list[Path]) -> None:
        with atomic_path(archive) as tmp, tarfile.open(tmp, "w:xz") as tar:
            for p in files:
                tar.add(p, arcname=p.relative_to(wd).as_posix(), recursive=False)

    if (wd / "config.json").is_file():
        with run_dir_lock(wd):  # refuses a directory a run is writing to
            keep = latest_checkpoint(wd)
            files = _members(wd, keep)
            write(files)
    elif (wd / "curve.json").is_file():
        from iters.core.baselines import training_lock

        with training_lock(wd, wait=False):  # refuses a baseline being trained
            keep, files = _baseline_members(wd)
            write(files)
    else:
        raise ValueError(f"{wd} is neither a run directory (no config.json) nor a baseline's (no curve.json)")
    return {"checkpoint": keep, "files": len(files), "bytes_in": sum(p.stat().st_size for p in files),
            "bytes_out": archive.stat().st_size}


def unpack_run(archive: str | Path, workdir: str | Path) -> dict[str, Any]:
    """Extract ``archive`` into ``workdir`` (which must be empty or absent); returns its latest checkpoint."""
    wd = Path(workdir)
    if wd.exists() and any(wd.iterdir()):
        raise FileExistsError(f"{wd} is not empty: unpack into a new directory (nothing there was changed)")
    with tarfile.open(archive, "r:xz") as tar:
        names = tar.getnames()
        if "config.json" not in names and "curve.json" not in names:
            raise ValueError(f"{archive} is not a run or baseline archive (no config.json or curve.json)")
        wd.mkdir(parents=True, exist_ok=True)
        tar.extractall(wd, filter="data")
    if "config.json" not in names:
        return {"checkpoint": _baseline_members(wd)[0], "files": len(names)}
    return {"checkpoint": latest_checkpoint(wd), "files": len(names)}


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("run-archive", help="pack a stopped run (or baseline) directory to resume it elsewhere, or unpack one",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="action", required=True)
    pk = sub.add_parser("pack", help="run directory -> .tar.xz (latest checkpoint whole, older models dropped)")
    pk.add_argument("workdir")
    pk.add_argument("archive")
    un = sub.add_parser("unpack", help=".tar.xz -> a new run directory")
    un.add_argument("archive")
    un.add_argument("workdir")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    try:
        if args.action == "pack":
            info = pack_run(args.workdir, args.archive)
            print(f"{args.archive}: {info['files']} files, checkpoint {info['checkpoint']}, "
                  f"{info['bytes_in'] / 1e6:.1f} MB -> {info['bytes_out'] / 1e6:.2f} MB")
        else:
            info = unpack_run(args.archive, args.workdir)
            print(f"{args.workdir}: {info['files']} files, resumes after checkpoint {info['checkpoint']}")
    except (OSError, ValueError, RuntimeError, tarfile.TarError) as exc:
        print(f"iters run-archive: {exc}", file=sys.stderr)
        return 2
    return 0
