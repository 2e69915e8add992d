"""A run packed after some iterations, unpacked elsewhere, continues exactly as the run that never stopped."""
from __future__ import annotations

import tarfile
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from iters.cli import main  # noqa: E402
from iters.core import loop  # noqa: E402
from iters.core.run_archive import latest_checkpoint, pack_run, unpack_run  # noqa: E402

from iters.core.baselines import baseline_dir, train_baseline  # noqa: E402
from iters.core.envs import get_task  # noqa: E402

from test_loop import TINY_DQN, always_mark, tiny_cfg  # noqa: E402

TIMINGS = {"train_seconds", "feedback_seconds", "eval_seconds"}


def _results(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]


def test_packed_run_resumes_elsewhere_exactly(tmp_path: Path) -> None:
    whole = loop.run_iters(tiny_cfg(tmp_path / "whole", n=3), always_mark, progress=False)
    loop.run_iters(tiny_cfg(tmp_path / "part", n=2), always_mark, progress=False)
    (tmp_path / "part/ckpt/.iter_9-tmp").mkdir()  # what an interrupted atomic save leaves behind

    info = pack_run(tmp_path / "part", tmp_path / "part.tar.xz")
    assert info["checkpoint"] == 2 and info["bytes_out"] < info["bytes_in"]
    with tarfile.open(tmp_path / "part.tar.xz") as tar:
        names = set(tar.getnames())
    assert {"config.json", "ckpt/iter_2/model.zip", "ckpt/iter_2/replay_buffer.pkl", "ckpt/iter_1/meta.json",
            "feedback/iter_0/buffer.npz", "feedback/iter_2/buffer.npz", "summary/iter_1.pkl"} <= names
    assert "ckpt/iter_1/model.zip" not in names and ".lock" not in names
    assert not any(part.startswith(".") for n in names for part in n.split("/"))

    assert unpack_run(tmp_path / "part.tar.xz", tmp_path / "moved")["checkpoint"] == 2
    resumed = loop.run_iters(tiny_cfg(tmp_path / "moved", n=3), always_mark, progress=False)
    assert [r["iteration"] for r in resumed] == [1, 2, 3]
    assert _results(resumed) == _results(whole)  # iterations 1–2 from the archive's caches, 3 trained anew
    assert latest_checkpoint(tmp_path / "moved") == 3


def test_archive_errors_name_what_to_fix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match="neither a run directory"):
        pack_run(tmp_path, tmp_path / "x.tar.xz")
    loop.run_iters(tiny_cfg(tmp_path / "run", n=1, k=100), always_mark, progress=False)
    archive = tmp_path / "run.tar.xz"
    assert main(["run-archive", "pack", str(tmp_path / "run"), str(archive)]) == 0
    with loop.run_dir_lock(tmp_path / "run"), pytest.raises(RuntimeError, match="in use by another process"):
        pack_run(tmp_path / "run", tmp_path / "y.tar.xz")
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy/keep.txt").write_text("mine")
    assert main(["run-archive", "unpack", str(archive), str(tmp_path / "busy")]) == 2
    assert "is not empty" in capsys.readouterr().err
    assert (tmp_path / "busy/keep.txt").read_text() == "mine" and len(list((tmp_path / "busy").iterdir())) == 1
    assert main(["run-archive", "unpack", str(archive), str(tmp_path / "new")]) == 0
    assert latest_checkpoint(tmp_path / "new") == 1



def test_a_run_packed_without_its_feedback_buffer_rebuilds_it_and_resumes_exactly(tmp_path: Path) -> None:
    """``--without-buffer``: only B⁽⁰⁾ goes in; unpack replays B from the cached summaries with the run's
    simulated user, checks it against the digest packed, and the run goes on as the one that never stopped."""
    from iters.core.buffer import FeedbackBuffer
    from iters.core.encoding import WindowCodec

    whole = loop.run_iters(tiny_cfg(tmp_path / "whole", n=3), progress=False)  # the config's simulated user
    loop.run_iters(tiny_cfg(tmp_path / "part", n=2), progress=False)
    assert [r["feedback"] for r in whole[:2]] == [1, 1]  # it marked: the buffer grew past B⁽⁰⁾
    codec = WindowCodec(get_task("gridworld"), tiny_cfg(tmp_path).resolved().l)
    packed = FeedbackBuffer.load(tmp_path / "part/feedback/iter_2/buffer.npz", codec).digest()

    assert main(["run-archive", "pack", "--without-buffer", str(tmp_path / "part"), str(tmp_path / "p.tar.xz")]) == 0
    with tarfile.open(tmp_path / "p.tar.xz") as tar:
        names = set(tar.getnames())
    assert "feedback/iter_0/buffer.npz" in names and "rebuild.json" in names
    assert not {"feedback/iter_1/buffer.npz", "feedback/iter_2/buffer.npz"} & names
    assert {"feedback/iter_1/result.json", "feedback/iter_2/rs.pt", "summary/iter_2.pkl"} <= names

    assert unpack_run(tmp_path / "p.tar.xz", tmp_path / "moved")["checkpoint"] == 2
    assert FeedbackBuffer.load(tmp_path / "moved/feedback/iter_2/buffer.npz", codec).digest() == packed
    assert not (tmp_path / "moved/rebuild.json").exists()
    resumed = loop.run_iters(tiny_cfg(tmp_path / "moved", n=3), progress=False)
    assert _results(resumed) == _results(whole)


def test_a_buffer_that_cannot_be_replayed_fails_the_unpack_with_its_reason(tmp_path: Path) -> None:
    """A run marked by another user than its configured one: the replayed marks differ, and unpack says so."""
    from iters.core.explanations import ActionExplanation
    from iters.core.spec import MarkSpec

    def two_marks(trajs, l):
        return [MarkSpec(0, 0, 3, ActionExplanation()), MarkSpec(1, 0, 2, ActionExplanation())]

    loop.run_iters(tiny_cfg(tmp_path / "run", n=2), two_marks, progress=False)
    pack_run(tmp_path / "run", tmp_path / "r.tar.xz", without_buffer=True)
    with pytest.raises(RuntimeError, match="could not be rebuilt: iteration 1: .*was not marked by"):
        unpack_run(tmp_path / "r.tar.xz", tmp_path / "moved")


def test_packed_baseline_trains_on_elsewhere_as_in_place(tmp_path: Path) -> None:
    task = get_task("gridworld")
    args = dict(env_kwargs=None, seed=0, k=150, dqn_kwargs=dict(TINY_DQN), eval_episodes=2)
    train_baseline(task, "env", n=2, artifacts=tmp_path / "a", **args)
    d = baseline_dir(tmp_path / "a", "env", task, {}, 0, 150, 2, dict(TINY_DQN), 2)
    info = pack_run(d, tmp_path / "m_env.tar.xz")
    assert info["checkpoint"] == 2
    with tarfile.open(tmp_path / "m_env.tar.xz") as tar:
        names = set(tar.getnames())
    assert names == {"curve.json", "model_2.zip", "checkpoint/model.zip", "checkpoint/replay_buffer.pkl",
                     "checkpoint/meta.json"}

    moved = tmp_path / "b" / d.relative_to(tmp_path / "a")
    assert main(["run-archive", "unpack", str(tmp_path / "m_env.tar.xz"), str(moved)]) == 0
    elsewhere = train_baseline(task, "env", n=3, artifacts=tmp_path / "b", **args)
    in_place = train_baseline(task, "env", n=3, artifacts=tmp_path / "a", **args)
    assert elsewhere == in_place and [r["iteration"] for r in elsewhere] == [1, 2, 3]
