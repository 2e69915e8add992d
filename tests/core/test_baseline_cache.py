"""The baseline cache: one process trains a directory at a time, another asking for it gets that curve."""
from __future__ import annotations

import json
import multiprocessing as mp
import os
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from iters.core.baselines import baseline_dir, train_baseline, training_lock  # noqa: E402
from iters.core.envs import get_task  # noqa: E402
from iters.core.run_archive import pack_run  # noqa: E402

from test_loop import TINY_DQN  # noqa: E402

ARGS = dict(env_kwargs=None, seed=0, k=150, n=2, dqn_kwargs=dict(TINY_DQN), eval_episodes=2)


def _train(artifacts: str) -> list[dict]:
    def trained(_done: int, _total: int) -> None:  # called only by a process that trains
        (Path(artifacts) / f"trained-by-{os.getpid()}").touch()

    return train_baseline(get_task("gridworld"), "env", artifacts=artifacts, progress=trained, **ARGS)


def test_two_processes_asking_for_one_baseline_train_it_once(tmp_path: Path) -> None:
    with mp.get_context("spawn").Pool(2) as pool:
        first, second = pool.map(_train, [str(tmp_path)] * 2)
    assert first == second and [r["iteration"] for r in first] == [1, 2]
    assert len(list(tmp_path.glob("trained-by-*"))) == 1  # the other one waited and read its curve
    d = baseline_dir(tmp_path, "env", get_task("gridworld"), {}, 0, 150, 2, dict(TINY_DQN), 2)
    assert json.loads((d / "curve.json").read_text()) == first
    assert json.loads((d / "checkpoint/meta.json").read_text())["iteration"] == 2


def test_a_baseline_in_training_is_not_packed(tmp_path: Path) -> None:
    _train(str(tmp_path))
    d = baseline_dir(tmp_path, "env", get_task("gridworld"), {}, 0, 150, 2, dict(TINY_DQN), 2)
    with training_lock(d), pytest.raises(RuntimeError, match="in use by another process"):
        pack_run(d, tmp_path / "m_env.tar.xz")
    assert not (tmp_path / "m_env.tar.xz").exists()
    assert pack_run(d, tmp_path / "m_env.tar.xz")["checkpoint"] == 2
