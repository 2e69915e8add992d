"""Mid-chunk checkpoints: a chunk stopped part-way resumes from its last one and ends bitwise as a chunk
that was never stopped (model, replay buffer, ε), with one env and with two env processes."""
from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import DQN  # noqa: E402

from iters.core import chunk_checkpoint, loop, training  # noqa: E402
from iters.core.explanations import ActionExplanation  # noqa: E402

TINY_DQN = {"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50, "buffer_size": 2000}


class Stop(Exception):
    pass


def _cfg(wd: Path, env: str = "gridworld", n_envs: int = 1, k: int = 700, every: int = 200) -> loop.RunConfig:
    return loop.RunConfig(env=env, workdir=str(wd), k=k, n=2, p=100, eval_episodes=2, summary_episodes=2,
                          b0_episodes=2, dqn=dict(TINY_DQN), n_envs=n_envs, checkpoint_every=every)


def _stop_after(steps: int):
    def cb(done: int, total: int) -> None:
        if done >= steps:
            raise Stop(done)
    return cb


def _state(wd: Path, i: int) -> tuple[dict, np.ndarray, np.ndarray]:
    ck = wd / "ckpt" / f"iter_{i}"
    model = DQN.load(ck / "model.zip", device="cpu")
    model.load_replay_buffer(ck / "replay_buffer.pkl")
    weights = {k: v.clone() for k, v in model.policy.state_dict().items()}
    rb = model.replay_buffer
    return weights, rb.observations.copy(), rb.rewards.copy()


def _same(a: tuple, b: tuple) -> bool:
    wa, oa, ra = a
    wb, ob, rb = b
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa) and \
        np.array_equal(oa, ob) and np.array_equal(ra, rb)


@pytest.mark.parametrize("env, n_envs", [("gridworld", 1), ("gridworld", 2), ("inventory", 1), ("highway", 2)])
def test_a_chunk_stopped_mid_way_resumes_and_ends_as_if_never_stopped(tmp_path: Path, env: str, n_envs: int) -> None:
    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    for wd in (straight, stopped):
        loop.init_run(_cfg(wd, env, n_envs))
        loop.train_chunk(_cfg(wd, env, n_envs), 1)
        trajs = loop.summarize(_cfg(wd, env, n_envs), 1)
        loop.apply_feedback(_cfg(wd, env, n_envs), 1, [(trajs[0], 0, 3, ActionExplanation())])
    # chunk 2 (shaped by R_s, from checkpoint 1, relabelled) stopped after its second mid-chunk checkpoint
    loop.train_chunk(_cfg(straight, env, n_envs), 2)
    with pytest.raises(Stop):
        loop.train_chunk(_cfg(stopped, env, n_envs), 2, _stop_after(530), progress_every=10)
    partial = chunk_checkpoint.partial_path(stopped, 2)
    meta = json.loads((partial / "meta.json").read_text())
    assert meta["done"] == 400 and meta["n_envs"] == n_envs
    # whatever this process did meanwhile to the global generators, the resumed chunk is the same chunk
    random.seed(123), np.random.seed(123), torch.manual_seed(123)
    seen: list[int] = []
    resumed = loop.train_chunk(_cfg(stopped, env, n_envs), 2, lambda d, t: seen.append(d), progress_every=100)
    assert resumed["resumed_at"] == 400 and resumed["start_steps"] == 700 and resumed["shaped"]
    assert resumed["num_timesteps"] == 1400 and seen[0] > 400 and seen[-1] == 700
    assert not partial.exists()  # the finished chunk's checkpoint replaces it
    assert _same(_state(straight, 2), _state(stopped, 2))


def test_every_bounds_the_unsaved_transitions_and_zero_turns_it_off(tmp_path: Path) -> None:
    wd = tmp_path / "run"
    cfg = _cfg(wd, n_envs=2, k=700, every=150)
    loop.init_run(cfg)
    saves: list[int] = []
    orig = chunk_checkpoint.save_partial

    def spy(model, path, chunk_start, meta=None):
        saves.append(int(model.num_timesteps) - chunk_start)
        return orig(model, path, chunk_start, meta)
    chunk_checkpoint.save_partial = spy
    try:
        loop.train_chunk(cfg, 1)
        assert saves == [150, 300, 450, 600]  # a rollout is 2 transitions: never more than 150 unsaved
        saves.clear()
        off = tmp_path / "off"
        loop.init_run(_cfg(off, every=0))
        loop.train_chunk(_cfg(off, every=0), 1)
        assert saves == []
    finally:
        chunk_checkpoint.save_partial = orig


def test_an_unusable_mid_chunk_checkpoint_is_dropped_and_the_chunk_starts_over(tmp_path: Path) -> None:
    wd = tmp_path / "run"
    cfg = _cfg(wd)
    loop.init_run(cfg)
    with pytest.raises(Stop):
        loop.train_chunk(cfg, 1, _stop_after(300), progress_every=10)
    partial = chunk_checkpoint.partial_path(wd, 1)
    (partial / "state.pkl").write_bytes(b"not a pickle")
    meta = loop.train_chunk(cfg, 1)
    assert meta["resumed_at"] == 0 and meta["num_timesteps"] == 700 and not partial.exists()
    assert training.checkpoint_complete(wd / "ckpt" / "iter_1")



def _killed_after_final_save(monkeypatch: pytest.MonkeyPatch, cfg: loop.RunConfig, i: int) -> None:
    """Train chunk i, the worker dying right after its checkpoint is saved (before its partial is removed)."""
    orig = chunk_checkpoint.discard

    def killed(path) -> None:
        raise Stop(path)
    monkeypatch.setattr(chunk_checkpoint, "discard", killed)
    with pytest.raises(Stop):
        loop.train_chunk(cfg, i)
    monkeypatch.setattr(chunk_checkpoint, "discard", orig)
    assert training.checkpoint_complete(Path(cfg.workdir) / "ckpt" / f"iter_{i}")
    assert (chunk_checkpoint.partial_path(cfg.workdir, i) / "meta.json").is_file()


def test_a_stop_between_the_final_save_and_the_removal_leaves_no_partial_behind(tmp_path: Path,
                                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = _cfg(tmp_path / "run")
    loop.init_run(cfg)
    _killed_after_final_save(monkeypatch, cfg, 1)
    # the retried task finds the chunk done: it answers the checkpoint's meta and removes the partial
    meta = loop.train_chunk(cfg, 1)
    assert meta["num_timesteps"] == 700 and not chunk_checkpoint.partial_path(cfg.workdir, 1).exists()


def test_a_starting_chunk_removes_every_other_chunks_partial_and_resumes_from_its_own(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    wd = tmp_path / "run"
    cfg = _cfg(wd)
    loop.init_run(cfg)
    _killed_after_final_save(monkeypatch, cfg, 1)
    trajs = loop.summarize(cfg, 1)
    loop.apply_feedback(cfg, 1, [(trajs[0], 0, 3, ActionExplanation())])
    with pytest.raises(Stop):
        loop.train_chunk(cfg, 2, _stop_after(530), progress_every=10)
    assert not chunk_checkpoint.partial_path(wd, 1).exists()  # chunk 1 is done: gone when chunk 2 started
    own = chunk_checkpoint.partial_path(wd, 2)
    assert json.loads((own / "meta.json").read_text())["done"] == 400
    # one of a later chunk of a history the run went back from, and temporaries of saves killed part-way
    ckpt = wd / "ckpt"
    stale = [ckpt / "partial_3", ckpt / ".partial_1-k1ll3d", ckpt / ".partial_3-old-99"]
    for path in stale:
        shutil.copytree(own, path)
    kept = [ckpt / ".partial_2-saving", ckpt / "partial_10x"]  # chunk 2's own save under way; not a partial
    for path in kept:
        path.mkdir()
    seen: list[bool] = []
    meta = loop.train_chunk(cfg, 2, lambda d, t: seen.append(any(p.exists() for p in stale)), progress_every=100)
    assert meta["resumed_at"] == 400 and meta["num_timesteps"] == 1400  # resumed from its own partial
    assert seen and not any(seen) and all(p.exists() for p in kept) and not own.exists()
