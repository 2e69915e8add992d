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

With ``--without-buffer`` the feedback buffers B of iterations 1… stay out as well (on Highway at the paper's
budget B is 382 MB after 42 iterations, the rest of the run a few MB): unpack replays them from B⁽⁰⁾ and the
cached summaries with the run's simulated user (``loop.rebuild_feedback_buffer``) and checks the result
against the digest the archive recorded. Only for runs marked by their configured simulated user
(``iters reproduce``).

    iters run-archive pack --without-buffer runs/reproduce/<tag> seed0.tar.xz

A baseline's cache directory (``artifacts/baselines/<kind>-<env>-s<seed>-<hash>``, see baselines.py) packs
the same way: its curve, its checkpoint whole and the policy of its last chunk (what ``b0_policy = m_env``
loads), without the earlier chunks' policies; unpacked into the same path under another machine's
``--artifacts``, ``iters reproduce`` trains it on from that chunk.
"""
from __future__ import annotations

import argparse
import io
import json
import re
import sys
import tarfile
from pathlib import Path
from typing import Any

from iters.core.atomic import atomic_path

__all__ = ["latest_checkpoint", "latest_feedback", "pack_run", "unpack_run", "register"]

_CKPT = re.compile(r"^ckpt/iter_(\d+)/(model\.zip|replay_buffer\.pkl)$")
_BUFFER = re.compile(r"^feedback/iter_(\d+)/buffer\.npz$")
REBUILD = "rebuild.json"  # the archive's record of the feedback buffer it left out


def latest_checkpoint(workdir: str | Path) -> int | None:
    """The last chunk whose checkpoint can be trained on (model, replay buffer and meta all present)."""
    from iters.core.training import checkpoint_complete

    done = [int(p.name.split("_")[1]) for p in Path(workdir).glob("ckpt/iter_*")
            if checkpoint_complete(p) and (p / "replay_buffer.pkl").exists()]
    return max(done) if done else None


def _members(wd: Path, keep_ckpt: int | None, without_buffer: bool = False) -> list[Path]:
    files = []
    for p in sorted(wd.rglob("*")):
        rel = p.relative_to(wd).as_posix()
        if not p.is_file() or any(part.startswith(".") for part in Path(rel).parts):
            continue  # .lock and the hidden tmp dirs of interrupted atomic writes
        m = _CKPT.match(rel)
        if m and int(m.group(1)) != keep_ckpt:
            continue
        b = _BUFFER.match(rel)
        if without_buffer and b and int(b.group(1)) > 0:
            continue
        files.append(p)
    return files


def _run_config(wd: Path) -> Any:
    """The run's RunConfig from its config.json, pointed at ``wd`` (where it is now)."""
    from iters.core.loop import RunConfig

    return RunConfig.model_validate({**json.loads((wd / "config.json").read_text()), "workdir": str(wd)})


def latest_feedback(wd: Path) -> int:
    """The last iteration whose feedback result and buffer are in the run directory (0: B⁽⁰⁾ only)."""
    done = [int(p.parent.name.split("_")[1]) for p in wd.glob("feedback/iter_*/buffer.npz")
            if (p.parent / "result.json").is_file()]
    return max(done, default=0)


def _buffer_record(wd: Path) -> dict[str, Any]:
    from iters.core.buffer import FeedbackBuffer
    from iters.core.loop import _cfg

    c, task, codec, _ = _cfg(_run_config(wd))
    i = latest_feedback(wd)
    buf = FeedbackBuffer.load(wd / "feedback" / f"iter_{i}" / "buffer.npz", codec)
    return {"iteration": i, "rows": len(buf), "sha256": buf.digest()}


def _rebuild_buffer(wd: Path, record: dict[str, Any]) -> None:
    from iters.core.loop import rebuild_feedback_buffer

    i = int(record["iteration"])
    buf = rebuild_feedback_buffer(_run_config(wd), i)
    if len(buf) != int(record["rows"]) or buf.digest() != record["sha256"]:
        raise RuntimeError(f"the feedback buffer replayed for iteration {i} ({len(buf)} windows) differs from the "
                           f"one packed ({record['rows']} windows, sha256 {record['sha256'][:12]}…)")
    buf.save(wd / "feedback" / f"iter_{i}" / "buffer.npz")


def _baseline_chunks(d: Path) -> int:
    return len(json.loads((d / "curve.json").read_text()))


def _baseline_members(d: Path) -> tuple[int | None, list[Path]]:
    from iters.core.training import checkpoint_complete

    ck = d / "checkpoint"
    keep = int(json.loads((ck / "meta.json").read_text()).get("iteration", 0)) if checkpoint_complete(ck) else None
    files = [d / "curve.json"] + ([p for p in sorted(ck.rglob("*")) if p.is_file()] if keep else [])
    last = d / f"model_{_baseline_chunks(d)}.zip"
    return keep, files + ([last] if last.is_file() else [])


def pack_run(workdir: str | Path, archive: str | Path, without_buffer: bool = False) -> dict[str, Any]:
    """Write ``archive`` (.tar.xz) from a stopped run directory or baseline cache directory; returns what
    went in. ``without_buffer`` (run directories): leave the feedback buffers after B⁽⁰⁾ out, for unpack
    to replay (module docstring)."""
    from iters.core.loop import run_dir_lock

    wd = Path(workdir)
    archive = Path(archive)

    def write(files: list[Path], record: dict[str, Any] | None = None) -> None:
        with atomic_path(archive) as tmp, tarfile.open(tmp, "w:xz") as tar:
            for p in files:
                tar.add(p, arcname=p.relative_to(wd).as_posix(), recursive=False)
            if record is not None:
                data = json.dumps({"feedback_buffer": record}, indent=1).encode()
                info = tarfile.TarInfo(REBUILD)
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))

    if (wd / "config.json").is_file():
        with run_dir_lock(wd):  # refuses a directory a run is writing to
            keep = latest_checkpoint(wd)
            record = _buffer_record(wd) if without_buffer and latest_feedback(wd) > 0 else None
            files = _members(wd, keep, without_buffer=record is not None)
            write(files, record)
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
    if REBUILD in names:
        record = json.loads((wd / REBUILD).read_text())["feedback_buffer"]
        try:
            _rebuild_buffer(wd, record)
        except Exception as exc:
            raise RuntimeError(f"{wd} was unpacked, but its feedback buffer could not be rebuilt: {exc}") from exc
        (wd / REBUILD).unlink()
    return {"checkpoint": latest_checkpoint(wd), "files": len(names)}


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("run-archive", help="pack a stopped run (or baseline) directory to resume it elsewhere, or unpack one",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="action", required=True)
    pk = sub.add_parser("pack", help="run directory -> .tar.xz (latest checkpoint whole, older models dropped)")
    pk.add_argument("--without-buffer", action="store_true",
                    help="leave the feedback buffers after B⁽⁰⁾ out: unpack replays them from the marks (runs of iters reproduce)")
    pk.add_argument("workdir")
    pk.add_argument("archive")
    un = sub.add_parser("unpack", help=".tar.xz -> a new run directory")
    un.add_argument("archive")
    un.add_argument("workdir")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    try:
        if args.action == "pack":
            info = pack_run(args.workdir, args.archive, without_buffer=args.without_buffer)
            print(f"{args.archive}: {info['files']} files, checkpoint {info['checkpoint']}, "
                  f"{info['bytes_in'] / 1e6:.1f} MB -> {info['bytes_out'] / 1e6:.2f} MB")
        else:
            info = unpack_run(args.archive, args.workdir)
            print(f"{args.workdir}: {info['files']} files, resumes after checkpoint {info['checkpoint']}")
    except (OSError, ValueError, RuntimeError, tarfile.TarError) as exc:
        print(f"iters run-archive: {exc}", file=sys.stderr)
        return 2
    return 0
