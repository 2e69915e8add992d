"""Chunks stepped by several env processes (n_envs = 2): same learning per transition, transitions counted,
deterministic per seed, checkpoints, relabelling and resume after SIGKILL."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv  # noqa: E402

from iters.core import loop, training  # noqa: E402
from iters.core.envs.registry import get_task  # noqa: E402
from iters.core.reward_model import RewardModel  # noqa: E402
from iters.core.shaping import shaped_sum  # noqa: E402

TINY = {"policy_kwargs": {"net_arch": [16]}, "learning_starts": 50, "buffer_size": 1000}


class StepLog(BaseCallback):
    """(num_timesteps, ε) at every vec-step."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, float]] = []

    def _on_step(self) -> bool:
        self.rows.append((int(self.model.num_timesteps), float(self.model.exploration_rate)))
        return True


def _weights(model) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def _chunk(task, n_envs: int, seed: int, k: int, rs=None, lmbda: float = 0.0, callback=None):
    env = training.make_train_env(task, {}, 5, rs, lmbda, seed=11, n_envs=n_envs)
    model = training.build_model(task, env, seed, TINY)
    training.train_chunk(model, k, 1, callback)
    return model, env


def test_kwargs_keep_one_update_per_transition_and_k_rounds_up() -> None:
    kw = training.dqn_kwargs_for(get_task("highway"))
    assert training.dqn_kwargs_for_envs(kw, 1) is kw
    two = training.dqn_kwargs_for_envs(kw, 2)
    assert two["gradient_steps"] == 2 and two["train_freq"] == 1 and kw["gradient_steps"] == 1
    assert two["target_update_interval"] == kw["target_update_interval"]  # SB3 divides it by n itself
    assert training.dqn_kwargs_for_envs({**kw, "gradient_steps": -1}, 3)["gradient_steps"] == -1
    with pytest.raises(ValueError, match="episode"):
        training.dqn_kwargs_for_envs({**kw, "train_freq": (1, "episode")}, 2)
    assert [training.chunk_transitions(k, 2) for k in (300, 301)] == [300, 302]
    assert training.chunk_transitions(301, 1) == 301
    with pytest.raises(ValueError):
        training.make_train_env(get_task("gridworld"), {}, 5, None, 0.0, 0, n_envs=0)
    with pytest.raises(ValueError, match="n_envs"):
        loop.RunConfig(env="gridworld", workdir="/tmp/x", n_envs=0)
    assert loop.RunConfig(env="gridworld", workdir="/tmp/x").resolved().n_envs == 1
    from iters.core.envs.highway import default_env_processes

    assert loop.RunConfig(env="highway", workdir="/tmp/x").resolved().n_envs == default_env_processes()
    assert loop.RunConfig(env="highway", workdir="/tmp/x", n_envs=3).resolved().n_envs == 3


def test_two_envs_same_seed_same_q_network_and_one_process_gives_the_same() -> None:
    task = get_task("gridworld")
    a, env_a = _chunk(task, 2, seed=0, k=300)
    b, env_b = _chunk(task, 2, seed=0, k=300)
    c, env_c = _chunk(task, 2, seed=1, k=300)
    one, env_1 = _chunk(task, 1, seed=0, k=300)
    assert isinstance(env_a, SubprocVecEnv)
    assert _same(_weights(a), _weights(b)) and not _same(_weights(a), _weights(c))
    # the learning per transition is the same: as many updates for the same k, from the same first one
    assert a.num_timesteps == one.num_timesteps == 300 and a._n_updates == one._n_updates == 250
    assert a.gradient_steps == 2 and one.gradient_steps == 1
    assert a.replay_buffer.observations.shape[:2] == (500, 2) and a.replay_buffer.pos == 150
    # the two sub-envs act and move on their own
    buf = a.replay_buffer
    assert not np.array_equal(buf.actions[:150, 0], buf.actions[:150, 1])
    assert not np.array_equal(buf.observations[:150, 0], buf.observations[:150, 1])
    for env in (env_a, env_b, env_c, env_1):
        env.close()
    # the same sub-envs stepped in this process give the same transitions
    dummy = DummyVecEnv([training._SubEnvFactory(task, {}, 5, None, 0.0, 11, i) for i in range(2)])
    d = training.build_model(task, dummy, 0, TINY)
    training.train_chunk(d, 300, 1)
    dummy.close()
    assert _same(_weights(a), _weights(d)) and np.array_equal(buf.observations, d.replay_buffer.observations)
    # a daemonic process (a Celery prefork pool child) starts env processes of its own too: same result
    import billiard

    with billiard.Pool(1) as pool:
        env_kind, weights = pool.apply(_chunk_in_pool_child, (2, 0, 300))
    assert env_kind == "SubprocVecEnv" and _same(_weights(a), weights)


def _chunk_in_pool_child(n_envs: int, seed: int, k: int) -> tuple[str, dict[str, torch.Tensor]]:
    import multiprocessing

    assert multiprocessing.current_process().daemon
    model, env = _chunk(get_task("gridworld"), n_envs, seed=seed, k=k)
    env.close()
    return type(env).__name__, _weights(model)


def test_progress_and_epsilon_count_transitions() -> None:
    task = get_task("inventory")
    calls: list[tuple[int, int]] = []
    k = training.chunk_transitions(301, 2)
    log = StepLog()
    model, env = _chunk(task, 2, 0, 301, callback=[log, training.ProgressCallback(
        lambda d, t: calls.append((d, t)), k, every=100)])
    env.close()
    assert model.num_timesteps == k == 302
    assert calls == [(2, 302), (100, 302), (200, 302), (300, 302), (302, 302)]  # first: after one vec-step
    steps = [s for s, _ in log.rows]
    assert steps == list(range(2, 303, 2))  # one callback per vec-step, num_timesteps grows by 2
    sch = training.ChunkEpsilon(0, k, training.exploration_fraction(1), 1.0, 0.05)
    # SB3 sets ε after a vec-step's callbacks: the ε a vec-step uses is the schedule at the transitions
    # done before it
    for (before, _), (s, eps) in zip(log.rows, log.rows[1:]):
        assert eps == pytest.approx(sch.at_chunk_step(before)), s
    assert log.rows[1][1] > 0.98 and log.rows[-1][1] == pytest.approx(0.05)
    assert log.rows[60][1] == pytest.approx(1.0 - 0.95 * 120 / (0.79 * 302))  # 120 transitions in, not 60


def test_two_env_checkpoint_load_continue_and_relabel(tmp_path: Path) -> None:
    task = get_task("gridworld")
    rs = RewardModel(task.window_size(5), seed=0)
    model, env = _chunk(task, 2, 0, 200, rs=rs, lmbda=0.5)
    env.close()
    training.save_checkpoint(model, tmp_path / "ck", {"iteration": 1})
    meta = json.loads((tmp_path / "ck/meta.json").read_text())
    assert meta["n_envs"] == 2 and meta["num_timesteps"] == 200 and meta["buffer_pos"] == 100
    assert training.checkpoint_n_envs(tmp_path / "ck") == 2
    with pytest.raises(ValueError, match="n_envs=2"):
        training.load_checkpoint(tmp_path / "ck", training.make_shaped_env(task, {}, 5, None, 0.0, 0))
    del model
    env = training.make_train_env(task, {}, 5, None, 0.0, seed=12, n_envs=2)
    model = training.load_checkpoint(tmp_path / "ck", env)
    buf = model.replay_buffer
    assert model.num_timesteps == 200 and buf.pos == 100 and buf.n_envs == 2 and model.gradient_steps == 2
    assert buf.n_valid[:100].min() >= 1 and buf.n_valid[:100].max() == 5
    # relabel: every stored (row, env) transition gets R_env + λ·Σ R_s of its own windows
    rs2 = RewardModel(task.window_size(5), seed=3)
    assert buf.relabel(rs2, 2.0) == 200
    want = buf.base_rewards[:100] + 2.0 * np.stack(
        [shaped_sum(rs2, buf.windows[:100, e], buf.n_valid[:100, e]) for e in range(2)], axis=1)
    np.testing.assert_allclose(buf.rewards[:100], want, rtol=1e-5, atol=1e-6)
    assert not np.allclose(buf.rewards[:100, 0], buf.rewards[:100, 1])
    assert buf.relabel(None, 0.0) == 200 and np.array_equal(buf.rewards[:100], buf.base_rewards[:100])
    calls: list[int] = []
    training.train_chunk(model, 200, 2, training.ProgressCallback(lambda d, t: calls.append(d), 200, every=50))
    env.close()
    assert model.num_timesteps == 400 and buf.pos == 200 and calls == [2, 50, 100, 150, 200, 200]


def _loop_cfg(wd: Path, n_envs: int | None = 2, k: int = 301, n: int = 2) -> loop.RunConfig:
    return loop.RunConfig(env="gridworld", workdir=str(wd), k=k, n=n, p=100, eval_episodes=3, summary_episodes=3,
                          b0_episodes=3, dqn={"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50,
                                              "buffer_size": 2000}, n_envs=n_envs)


def test_loop_chunks_with_two_envs_restart_identically(tmp_path: Path) -> None:
    cfg = _loop_cfg(tmp_path / "run")
    loop.init_run(cfg)
    m1 = loop.train_chunk(cfg, 1)
    m2 = loop.train_chunk(cfg, 2)
    assert (m1["n_envs"], m1["num_timesteps"], m2["start_steps"], m2["num_timesteps"]) == (2, 302, 302, 604)
    from stable_baselines3 import DQN
    first = _weights(DQN.load(tmp_path / "run/ckpt/iter_2/model.zip", device="cpu"))
    # a chunk that died restarts from the previous checkpoint: the same chunk again, also when the run's
    # config now asks for another n (the checkpoint's n is kept)
    import shutil
    shutil.rmtree(tmp_path / "run/ckpt/iter_2")
    again = loop.train_chunk(_loop_cfg(tmp_path / "run", n_envs=1), 2)
    assert again["n_envs"] == 2 and again["num_timesteps"] == 604
    assert _same(first, _weights(DQN.load(tmp_path / "run/ckpt/iter_2/model.zip", device="cpu")))


KILL_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {testdir!r})
    from pathlib import Path
    from test_loop import always_mark
    from test_training_vec_env import _loop_cfg
    from iters.core import loop
    if __name__ == "__main__":
        loop.run_iters(_loop_cfg(Path({wd!r}), k={k}, n=2), always_mark, progress=False)
""")


def _descendants(pid: int) -> set[int]:
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


def _forkserver_family(pid: int) -> set[int]:
    """The forkserver below ``pid`` and the env processes forked from it (they share its command line)."""
    out = set()
    for p in _descendants(pid):
        try:
            if b"forkserver" in (Path("/proc") / str(p) / "cmdline").read_bytes():
                out.add(p)
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigkill_mid_chunk_leaves_no_env_process_and_resume_matches(tmp_path: Path) -> None:
    from test_loop import always_mark

    wd, k = tmp_path / "run", 601
    script = tmp_path / "train.py"
    script.write_text(KILL_SCRIPT.format(testdir=str(Path(__file__).parent), wd=str(wd), k=k))
    proc = subprocess.Popen([sys.executable, str(script)], start_new_session=True)
    try:
        deadline = time.time() + 120
        while not (wd / "ckpt/iter_1/meta.json").exists():
            assert proc.poll() is None, "the training process ended before the first checkpoint"
            assert time.time() < deadline
            time.sleep(0.1)
        while len(_forkserver_family(proc.pid)) < 3:  # inside chunk 2: forkserver + 2 env processes
            assert time.time() < deadline and proc.poll() is None
            time.sleep(0.05)
        envs = _descendants(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)  # the main process only: its env processes must go by themselves
        proc.wait(timeout=30)
        deadline = time.time() + 20
        while any(_alive(p) for p in envs):
            assert time.time() < deadline, "env processes outlived the killed training process"
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not training.checkpoint_complete(wd / "ckpt/iter_2")
    resumed = loop.run_iters(_loop_cfg(wd, k=k), always_mark, progress=False)
    straight = loop.run_iters(_loop_cfg(tmp_path / "straight", k=k), always_mark, progress=False)

    def strip(rows: list[dict]) -> list[dict]:
        return [{key: v for key, v in r.items() if not key.endswith("seconds")} for r in rows]
    assert strip(resumed) == strip(straight) and len(resumed) == 2
    meta = json.loads((wd / "ckpt/iter_2/meta.json").read_text())
    assert meta["n_envs"] == 2 and meta["start_steps"] == 602 and meta["num_timesteps"] == 2 * 602


def test_reproduce_n_envs_is_a_run_parameter_with_its_own_run_directory() -> None:
    import argparse

    from iters.core import reproduce

    parser = argparse.ArgumentParser()
    reproduce.register(parser.add_subparsers())

    def plan(*extra: str) -> tuple[list[dict], dict]:
        args = parser.parse_args(["reproduce", "--seeds", "0", "--workdir", "/r", "--no-baselines", *extra])
        return reproduce.plan(args)

    (plain,), meta = plan("--env", "gridworld")
    (two,), meta2 = plan("--env", "gridworld", "--n-envs", "2")
    assert plain["cfg"]["n_envs"] == 1 and meta["n_envs"] == 1 and not plain["cfg"]["workdir"].endswith("-e1")
    assert two["cfg"]["n_envs"] == 2 and meta2["n_envs"] == 2
    assert two["cfg"]["workdir"] == plain["cfg"]["workdir"] + "-e2"
    (hw,), _ = plan("--env", "highway")
    from iters.core.envs.highway import default_env_processes

    n = default_env_processes()
    assert hw["cfg"]["n_envs"] == n and hw["cfg"]["workdir"].endswith("" if n == 1 else f"-e{n}")
    assert plan("--env", "highway", "--n-envs", "1")[0][0]["cfg"]["n_envs"] == 1
    with pytest.raises(SystemExit):
        plan("--env", "gridworld", "--n-envs", "0")


def test_highway_steps_twice_as_many_env_processes_as_cpus_at_most_four(monkeypatch) -> None:
    import os

    from iters.core.envs.highway import default_env_processes

    for cpus, expected in ((1, 1), (2, 4), (3, 4), (8, 4)):
        monkeypatch.setattr(os, "sched_getaffinity", lambda _pid, n=cpus: set(range(n)))
        assert default_env_processes() == expected


def _explode() -> None:
    raise RuntimeError("cannot be rebuilt here")


class _Unloadable:
    """Pickles in the env process; unpickling it in this process raises."""

    def __reduce__(self):
        return _explode, ()


def _env_with_a_large_unloadable_attr() -> gym.Env:
    env = gym.make("CartPole-v1")
    env.unwrapped.bulk = np.zeros(1 << 18)  # 2 MB: more than a pipe holds, so the sender blocks
    env.unwrapped.unloadable = _Unloadable()
    return env


def test_a_chunk_env_closes_after_an_answer_fails_to_load() -> None:
    """When an env process's answer cannot be loaded here, the others are blocked sending theirs; closing
    the env after that error stops them instead of waiting for them forever (SB3's close would)."""
    env = SubprocVecEnv([_env_with_a_large_unloadable_attr] * 3, start_method="fork")
    with pytest.raises(RuntimeError, match="cannot be rebuilt"):
        env.get_attr("__dict__")
    t = time.perf_counter()
    training.close_train_env(env, failed=True)
    assert env.closed and all(not p.is_alive() for p in env.processes)
    assert time.perf_counter() - t < 30
