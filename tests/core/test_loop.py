"""A tiny end-to-end ITERS loop on GridWorld, and resuming it after the process is killed mid-chunk."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from iters.core import loop, training  # noqa: E402
from iters.core.explanations import ActionExplanation  # noqa: E402
from iters.core.spec import MarkSpec  # noqa: E402
from iters.core.shaping import shaped_sum  # noqa: E402

TINY_DQN = {"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50, "buffer_size": 2000}


def always_mark(trajs, l):
    """Marks the first 4 steps of the best trajectory every iteration (exercises feedback each time)."""
    return [MarkSpec(0, 0, 3, ActionExplanation())]


def tiny_cfg(workdir: Path, n: int = 2, k: int = 300) -> loop.RunConfig:
    return loop.RunConfig(env="gridworld", workdir=str(workdir), k=k, n=n, p=200, eval_episodes=4,
                          summary_episodes=4, b0_episodes=4, dqn=dict(TINY_DQN))


def test_tiny_loop_runs_and_steps_are_idempotent(tmp_path: Path) -> None:
    cfg = tiny_cfg(tmp_path / "run")
    rows = loop.run_iters(cfg, always_mark, progress=False)
    assert [r["iteration"] for r in rows] == [1, 2]
    assert rows[-1]["total_marks"] == 2 and rows[0]["feedback"] == 1
    assert {"env_return", "true_return", "goal", "buffer_size", "rs_train_loss"} <= set(rows[0])
    b0 = json.loads((tmp_path / "run/feedback/iter_0/result.json").read_text())["buffer_size"]
    assert rows[0]["buffer_size"] == b0 + 200 and rows[1]["buffer_size"] == b0 + 400
    fb2 = json.loads((tmp_path / "run/feedback/iter_2/result.json").read_text())
    assert fb2["mark_counts"] == [2.0]  # the same 4-turn window marked again (Algorithm 1)
    meta2 = loop.train_chunk(cfg, 2)
    assert meta2["start_steps"] == 300 and meta2["num_timesteps"] == 600 and meta2["shaped"]
    assert meta2["relabelled"] == 300
    summ = loop.summarize(cfg, 2)
    assert 1 <= len(summ) <= 10 and len(summ[0].frames) == summ[0].length + 1
    rets = [s.info["train_return"] for s in summ]
    assert rets == sorted(rets, reverse=True)
    # idempotent: a second call returns the stored result, not a new one
    assert loop.evaluate(cfg, 2) == loop.evaluate(cfg, 2)
    assert loop.apply_feedback(cfg, 2, []) == fb2
    # the replay buffer was checkpointed with the model
    model = training.load_checkpoint(tmp_path / "run/ckpt/iter_2", training.make_shaped_env(
        loop.get_task("gridworld"), {}, 5, None, 0.0, 0))
    assert model.num_timesteps == 600 and model.replay_buffer.pos == 600
    assert np.any(model.replay_buffer.n_valid[:600] == 5)


SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {testdir!r})
    from test_loop import tiny_cfg, always_mark
    from pathlib import Path
    from iters.core import loop
    loop.run_iters(tiny_cfg(Path({wd!r}), n=3, k={k}), always_mark, progress=False)
""")


def test_resume_after_kill(tmp_path: Path) -> None:
    wd, k = tmp_path / "run", 1500
    code = SCRIPT.format(testdir=str(Path(__file__).parent), wd=str(wd), k=k)
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    try:
        deadline = time.time() + 240
        while not (wd / "ckpt/iter_1/meta.json").exists():
            assert proc.poll() is None, "the training process ended before the first checkpoint"
            assert time.time() < deadline
            time.sleep(0.2)
        time.sleep(1.0)  # now inside feedback 1 or chunk 2
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not training.checkpoint_complete(wd / "ckpt/iter_3")
    cfg = tiny_cfg(wd, n=3, k=k)
    rows = loop.run_iters(cfg, always_mark, progress=False)  # resumes from what is on disk
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    for i in (1, 2, 3):
        meta = json.loads((wd / f"ckpt/iter_{i}/meta.json").read_text())
        assert meta["start_steps"] == (i - 1) * k and meta["num_timesteps"] == i * k
        assert meta["buffer_pos"] == min(i * k, 2000) % 2000 or meta["buffer_full"]
    # only complete checkpoints are visible (a killed save leaves at most a hidden tmp dir)
    assert all(training.checkpoint_complete(p) for p in (wd / "ckpt").glob("iter_*"))
    assert rows[-1]["total_marks"] == 3
    # pruning: only the last two replay buffers / feedback buffers (and B⁽⁰⁾) are kept
    assert not (wd / "ckpt/iter_1/replay_buffer.pkl").exists() and (wd / "ckpt/iter_2/replay_buffer.pkl").exists()
    assert not (wd / "feedback/iter_1/buffer.npz").exists() and (wd / "feedback/iter_0/buffer.npz").exists()


def test_reproduce_cli_writes_metrics_and_plot(tmp_path: Path) -> None:
    from iters.cli import main

    out = tmp_path / "out"
    rc = main(["reproduce", "--env", "gridworld", "--seeds", "0", "--k", "250", "--n", "1", "--p", "100",
               "--eval-episodes", "3", "--summary-episodes", "3", "--b0-episodes", "3", "--no-baselines", "--quiet",
               "--out", str(out), "--workdir", str(tmp_path / "runs"), "--artifacts", str(tmp_path / "art")])
    assert rc == 0
    rows = json.loads((out / "metrics.json").read_text())
    assert [r["method"] for r in rows] == ["ITERS"] and rows[0]["iteration"] == 1
    assert (out / "metrics.csv").read_text().splitlines()[0].startswith("method,")
    assert (out / "convergence.png").stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert "ITERS λ=0.1" in summary and summary["meta"]["k"] == 250


def test_reproduce_run_directories_differ_by_the_options_given() -> None:
    """A rerun with another --p or --summary-episodes must not resume a run made with other settings."""
    import argparse

    from iters.core import reproduce

    parser = argparse.ArgumentParser()
    reproduce.register(parser.add_subparsers())

    def workdirs(*extra: str) -> list[str]:
        args = parser.parse_args(["reproduce", "--env", "gridworld", "--seeds", "0", "--workdir", "/r", *extra])
        return [j["cfg"]["workdir"] for j in reproduce.plan(args)[0] if j["kind"] == "iters"]

    plain, se10, p100 = workdirs(), workdirs("--summary-episodes", "10"), workdirs("--p", "100")
    assert len({plain[0], se10[0], p100[0]}) == 3
    assert plain == workdirs() and se10[0].endswith("-se10") and p100[0].endswith("-p100")


def test_a_run_directory_is_used_by_one_process_at_a_time(tmp_path: Path) -> None:
    wd = tmp_path / "run"
    code = ("import sys, time; from pathlib import Path; from iters.core.loop import run_dir_lock\n"
            "with run_dir_lock(Path(sys.argv[1])):\n    print('locked', flush=True); time.sleep(30)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(wd)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        cfg = loop.RunConfig(env="gridworld", workdir=str(wd), k=50, n=1, p=20, eval_episodes=1,
                             summary_episodes=1, b0_episodes=1, dqn=dict(TINY_DQN))
        with pytest.raises(RuntimeError, match="in use by another process"):
            loop.run_iters(cfg, progress=False)
    finally:
        holder.kill()
        holder.wait()
    with loop.run_dir_lock(wd):  # released when the holder died
        pass


def test_reproduce_baselines_only_and_n_zero() -> None:
    import argparse

    from iters.core import reproduce

    parser = argparse.ArgumentParser()
    reproduce.register(parser.add_subparsers())
    args = parser.parse_args(["reproduce", "--env", "gridworld", "--seeds", "0", "--baselines-only", "--baseline-n", "3"])
    jobs, _ = reproduce.plan(args)
    assert sorted(j["kind"] for j in jobs) == ["env", "true"] and all(j["cfg"]["n"] == 3 for j in jobs)
    with pytest.raises(SystemExit, match="at least 1"):
        reproduce.plan(parser.parse_args(["reproduce", "--env", "gridworld", "--n", "0"]))


def test_reproduce_user_variant_gets_its_run_directory_and_unknown_users_fail() -> None:
    import argparse

    from iters.core import reproduce

    parser = argparse.ArgumentParser()
    reproduce.register(parser.add_subparsers())
    base = ["reproduce", "--env", "inventory", "--seeds", "0", "--no-baselines", "--workdir", "/r"]
    plain = reproduce.plan(parser.parse_args(base))[0][0]["cfg"]
    summ = reproduce.plan(parser.parse_args([*base, "--user", "summary"]))[0][0]["cfg"]
    assert plain["simulated_user"] == "default" and summ["simulated_user"] == "summary"
    assert summ["workdir"] == plain["workdir"] + "-usummary"
    with pytest.raises(SystemExit, match="--user: .*no simulated user 'nobody'.*choices: default, summary"):
        reproduce.plan(parser.parse_args([*base, "--user", "nobody"]))


def test_run_config_user_picks_the_simulated_user(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """RunConfig.simulated_user="summary" makes the inventory run mark what the stricter user marks."""
    from iters.core import simulated_users

    seen: list[str] = []
    orig = simulated_users.inventory_user

    def spy(trajectories, l, inspect="best"):
        seen.append(inspect)
        return orig(trajectories, l, inspect)

    cfg = loop.RunConfig(env="inventory", workdir=str(tmp_path / "u"), k=60, n=1, p=20, eval_episodes=1,
                         summary_episodes=2, b0_episodes=2, simulated_user="nobody", dqn=dict(TINY_DQN))
    with pytest.raises(ValueError, match="no simulated user 'nobody'"):
        loop.run_iters(cfg, progress=False)
    monkeypatch.setattr(simulated_users, "inventory_user", spy)
    loop.run_iters(cfg.replace(simulated_user="summary"), progress=False)
    assert seen == ["summary"]


def test_b0_windows_full_keeps_only_length_l_windows(tmp_path: Path) -> None:
    """b0_windows="full": B⁽⁰⁾ holds one length-l window per step; "all" (default) every length 1..l."""
    from iters.core.buffer import FeedbackBuffer

    sizes = {}
    for mode in ("all", "full"):
        cfg = loop.RunConfig(env="gridworld", workdir=str(tmp_path / mode), k=100, n=1, p=50, eval_episodes=2,
                             summary_episodes=2, b0_episodes=3, b0_windows=mode, dqn=dict(TINY_DQN))
        assert loop.init_run(cfg)["b0_windows"] == mode
        c, _, codec, wd = loop._cfg(cfg)
        buf = FeedbackBuffer.load(wd / "feedback/iter_0/buffer.npz", codec)
        lengths = set(np.unique(buf.windows[:, -1]).astype(int).tolist())
        assert lengths == ({c.l} if mode == "full" else set(range(1, c.l + 1)))
        sizes[mode] = len(buf)
    assert sizes["full"] < sizes["all"]
    with pytest.raises(ValueError, match="b0_windows"):
        loop.RunConfig(env="gridworld", workdir=str(tmp_path / "x"), b0_windows="short")


def test_b0_from_m_env_keeps_the_buffer_and_the_baseline(tmp_path: Path) -> None:
    """B⁽⁰⁾ unrolled from M_env (Highway's setting): the buffer is written and M_env's model stays loadable."""
    from stable_baselines3 import DQN

    from iters.core.baselines import baseline_model_path

    cfg = loop.RunConfig(env="gridworld", workdir=str(tmp_path / "run"), k=100, n=1, p=50, eval_episodes=2,
                         summary_episodes=2, b0_episodes=2, b0_policy="m_env", dqn=dict(TINY_DQN))
    res = loop.init_run(cfg)
    assert res["b0_policy"] == "m_env" and res["buffer_size"] > 0
    assert (tmp_path / "run/feedback/iter_0/buffer.npz").exists()
    c = cfg.resolved()
    task = loop.get_task("gridworld")
    m_env = baseline_model_path(c.artifacts, "env", task, c.env_kwargs, c.seed, c.k, c.n, c.dqn, c.eval_episodes)
    DQN.load(m_env, device="cpu")  # still a model, not overwritten by the buffer
    assert loop.apply_feedback(cfg, 1, [])["buffer_size"] == res["buffer_size"]


def test_default_rs_fit_is_incremental_and_full_is_the_reference(tmp_path: Path) -> None:
    """The default refit trains on the new/recounted rows plus rehearsal (from the first fit on) with an
    Adam R_s and stops early (inputs raw on GridWorld, its environment default; scaled where asked);
    rs_fit="full" is the reference: RMSprop on raw inputs, 20 epochs over all of B."""
    from iters.core.reward_model import RewardModel

    assert tiny_cfg(tmp_path / "run").resolved().rs_scale_inputs is False  # GridWorld's default
    assert loop.RunConfig(env="inventory", workdir=str(tmp_path)).resolved().rs_scale_inputs is True
    cfg = tiny_cfg(tmp_path / "run").replace(rs_scale_inputs=True)
    assert cfg.rs_fit == "incremental"
    rows = loop.run_iters(cfg, always_mark, progress=False)
    fb1 = json.loads((tmp_path / "run/feedback/iter_1/result.json").read_text())
    fb2 = json.loads((tmp_path / "run/feedback/iter_2/result.json").read_text())
    assert fb1["rs_fit"] == "incremental" and 0 < fb1["n_per_epoch"] <= fb1["n"]
    assert fb2["mark_counts"] == [2.0] and fb2["n"] == rows[1]["buffer_size"]
    assert 0 < fb2["n_per_epoch"] <= fb2["n"] and 1 <= fb2["epochs"] <= 20
    assert fb2["rows_trained"] == fb2["epochs"] * fb2["n_per_epoch"] and fb2["fit_threads"] >= 1
    rs = RewardModel.load(tmp_path / "run/feedback/iter_2/rs.pt")
    assert rs.scaled and rs.optimizer_name == "adam"

    full = tiny_cfg(tmp_path / "full", n=1).replace(rs_fit="full")
    assert full.resolved().rs_scale_inputs is False
    loop.run_iters(full, always_mark, progress=False)
    fb = json.loads((tmp_path / "full/feedback/iter_1/result.json").read_text())
    assert "n_per_epoch" not in fb and fb["epochs"] == 20 and fb["rows_trained"] == 20 * round(fb["n"] * 0.8)
    rs = RewardModel.load(tmp_path / "full/feedback/iter_1/rs.pt")
    assert not rs.scaled and rs.optimizer_name == "rmsprop"
    with pytest.raises(ValueError, match="rs_fit"):
        loop.RunConfig(env="gridworld", workdir=str(tmp_path), rs_fit="sometimes")


def test_rule_scope_reaches_the_buffer_and_the_augmentation(tmp_path: Path) -> None:
    """RunConfig.rule_scope: "window" marks B⁽⁰⁾ windows of every length whose padded window satisfies the
    rule (more than "marked" does), the stored buffer records its scope, and the CLI flag tags the run."""
    import argparse

    from iters.core import reproduce
    from iters.core.buffer import FeedbackBuffer
    from iters.core.explanations import RuleExplanation
    from iters.core.simulated_users import INVENTORY_RULE
    from iters.core.spec import Trajectory

    daily = Trajectory(states=np.full((16, 1), 10.0, dtype=np.float32), actions=np.ones(15, dtype=np.int64),
                       env_rewards=np.zeros(15), true_rewards=np.zeros(15), train_rewards=np.zeros(15))
    matched = {}
    for scope in ("marked", "window"):
        cfg = loop.RunConfig(env="inventory", workdir=str(tmp_path / scope), k=100, n=1, p=300, eval_episodes=2,
                             summary_episodes=2, b0_episodes=20, rule_scope=scope, dqn=dict(TINY_DQN))
        loop.init_run(cfg)
        res = loop.apply_feedback(cfg, 1, [(daily, 0, 6, RuleExplanation(INVENTORY_RULE))])
        _, _, codec, wd = loop._cfg(cfg)
        buf = FeedbackBuffer.load(wd / "feedback/iter_1/buffer.npz", codec)
        assert buf.rule_scope == scope and res["mark_counts"] == [1.0]
        lengths = np.unique(buf.windows[:-300][buf.counts[:-300] == 1, -1]).astype(int).tolist()
        assert lengths == ([7] if scope == "marked" else list(range(1, 8)))
        matched[scope] = res["matched"]
    assert 0 < matched["marked"] < matched["window"]
    assert loop.RunConfig(env="inventory", workdir="/x").resolved().rule_scope == "window"  # its default
    assert loop.RunConfig(env="gridworld", workdir="/x").resolved().rule_scope == "marked"  # the generic one
    with pytest.raises(ValueError, match="rule_scope"):
        loop.RunConfig(env="inventory", workdir="/x", rule_scope="padding")
    parser = argparse.ArgumentParser()
    reproduce.register(parser.add_subparsers())
    base = ["reproduce", "--env", "inventory", "--seeds", "0", "--no-baselines", "--workdir", "/r"]
    plain = reproduce.plan(parser.parse_args(base))[0][0]["cfg"]
    window = reproduce.plan(parser.parse_args([*base, "--rule-scope", "window"]))[0][0]["cfg"]
    assert plain["rule_scope"] is None and window["rule_scope"] == "window"
    assert window["workdir"] == plain["workdir"] + "-rswindow"


def test_apply_feedback_rejects_an_unusable_mark_by_its_index(tmp_path: Path) -> None:
    """A rule that does not hold on its marked steps is the person's input: MarkRejected names the mark,
    and nothing of the iteration's feedback is written (a corrected resubmit starts afresh)."""
    from iters.core.augment import MarkRejected
    from iters.core.explanations import RuleExplanation

    cfg = tiny_cfg(tmp_path / "run", n=1, k=100)
    loop.init_run(cfg)
    loop.train_chunk(cfg, 1)
    t = loop.summarize(cfg, 1)[0]
    marks = [(t, 0, 1, ActionExplanation()), (t, 0, 1, RuleExplanation("COUNT(action >= 0) > 3"))]
    with pytest.raises(MarkRejected, match="do not satisfy") as e:
        loop.apply_feedback(cfg, 1, marks)
    assert e.value.index == 1 and e.value.others == []
    assert not (tmp_path / "run/feedback/iter_1/result.json").exists()
    assert loop.apply_feedback(cfg, 1, marks[:1])["marks"] == 1


def test_a_chunk_after_feedback_without_marks_keeps_its_stored_rewards(tmp_path: Path) -> None:
    """No refit in iteration 2's feedback: chunk 3 trains with the R_s chunk 2 had, so its replay buffer is
    not relabelled (its rewards are already that R_s's); after a refit it is."""
    marks_on = {1}
    calls = {"i": 0}

    def user(trajs, l):
        calls["i"] += 1
        return always_mark(trajs, l) if calls["i"] in marks_on else []

    cfg = tiny_cfg(tmp_path / "run", n=3)
    loop.run_iters(cfg, user, progress=False)
    assert loop.train_chunk(cfg, 2)["relabelled"] == 300  # iteration 1's feedback refitted R_s
    assert loop.train_chunk(cfg, 3)["relabelled"] == 0
    model = training.load_checkpoint(tmp_path / "run/ckpt/iter_3", training.make_shaped_env(
        loop.get_task("gridworld"), {}, 5, None, 0.0, 0))
    buf, rs = model.replay_buffer, loop.reward_model_in_force(cfg, 3)
    n = buf.filled()
    want = buf.base_rewards[:n, 0] + np.float32(cfg.resolved().lmbda) * shaped_sum(rs, buf.windows[:n, 0],
                                                                                   buf.n_valid[:n, 0])
    np.testing.assert_allclose(buf.rewards[:n, 0], want, rtol=1e-4, atol=1e-5)
