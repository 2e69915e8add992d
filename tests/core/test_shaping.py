"""Shaping wrapper: reward = R_env + λ·Σ_L R_s(suffix windows), and relabelling matches fresh shaping."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from iters.core.encoding import WindowCodec  # noqa: E402
from iters.core.envs.registry import get_task  # noqa: E402
from iters.core.reward_model import RewardModel  # noqa: E402
from iters.core.shaping import ShapedReward, ShapingReplayBuffer, shaped_sum  # noqa: E402

L_MAX = 5
C0, C_LEN, C_S0, C_A0 = 0.25, -0.5, 0.125, -1.0


def linear_model(task, l: int) -> RewardModel:
    """R_s(w) = C0 + C_LEN·L + C_S0·(first state's feature 0) + C_A0·(first action): padding-independent."""
    size = task.window_size(l)
    rm = RewardModel(size, seed=0)
    lin = torch.nn.Linear(size, 1)
    with torch.no_grad():
        lin.weight.zero_()
        lin.bias.fill_(C0)
        lin.weight[0, -1] = C_LEN
        lin.weight[0, 0] = C_S0
        lin.weight[0, (l + 1) * task.n_features] = C_A0
    rm.net = torch.nn.Sequential(lin)
    return rm


def rollout(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    states, rewards, infos = [obs.copy()], [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        states.append(obs.copy())
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            break
    return np.array(states), rewards, infos


def test_reward_equals_hand_computed_sum() -> None:
    task = get_task("gridworld")
    lmbda = 0.1
    env = ShapedReward(task.make_env(), task, WindowCodec(task, L_MAX), linear_model(task, L_MAX), lmbda, seed=1)
    acts = [1, 1, 0, 1, 1, 1, 0, 0, 1, 1]
    states, rewards, infos = rollout(env, acts, seed=3)
    for t, (r, info) in enumerate(zip(rewards, infos)):
        expected = 0.0
        for L in range(1, min(L_MAX, t + 1) + 1):
            first = t - L + 1
            expected += C0 + C_LEN * L + C_S0 * states[first][0] + C_A0 * acts[first]
        assert info["r_env"] == (1.0 if info.get("goal_reached") else (-1.0 if acts[t] == 0 else 0.0))
        assert r == pytest.approx(info["r_env"] + lmbda * expected, abs=1e-5), t
        assert info["shaping_n"] == min(L_MAX, t + 1)


def test_model_none_is_unshaped_and_windows_match_codec() -> None:
    task = get_task("gridworld")
    codec = WindowCodec(task, L_MAX)
    env = ShapedReward(task.make_env(), task, codec, None, 0.5, seed=0)
    acts = [1, 0, 1, 1, 0, 0, 1]
    states, rewards, infos = rollout(env, acts, seed=5)
    assert rewards == [i["r_env"] for i in infos]
    rng = np.random.default_rng(0)
    d = task.n_features
    for t, info in enumerate(infos):
        n = info["shaping_n"]
        for L in range(1, n + 1):
            ref = codec.segment_windows(states, np.array(acts[: len(infos)]), np.array([t - L + 1]), np.array([L]), rng)[0]
            got = info["shaping_windows"][L - 1]
            keep = np.zeros(codec.size, bool)
            keep[: (L + 1) * d] = True
            keep[(L_MAX + 1) * d:(L_MAX + 1) * d + L] = True
            keep[-1] = True
            np.testing.assert_array_equal(got[keep], ref[keep])
            lo, hi = task.lows, task.highs  # padding within bounds
            pad = got[(L + 1) * d:(L_MAX + 1) * d].reshape(-1, d)
            assert np.all((pad >= lo) & (pad <= hi))


def test_relabel_equals_fresh_shaping() -> None:
    task = get_task("gridworld")
    codec = WindowCodec(task, L_MAX)
    old, new = RewardModel(codec.size, seed=1), RewardModel(codec.size, seed=2)
    lmbda = 0.2
    env_old = ShapedReward(task.make_env(), task, codec, old, lmbda, seed=4)
    env_new = ShapedReward(task.make_env(), task, codec, new, lmbda, seed=4)
    buf = ShapingReplayBuffer(1000, env_old.observation_space, env_old.action_space, device="cpu",
                              window_count=L_MAX, window_size=codec.size)
    rng = np.random.default_rng(0)
    fresh = []
    for ep in range(3):
        acts = rng.integers(0, 2, size=60)
        o_old, _ = env_old.reset(seed=ep)
        env_new.reset(seed=ep)
        for a in acts:
            o2, r_old, term, trunc, info = env_old.step(int(a))
            _, r_new, *_ = env_new.step(int(a))
            buf.add(o_old[None], o2[None], np.array([a]), np.array([r_old]), np.array([term]), [info])
            fresh.append(r_new)
            o_old = o2
            if term or trunc:
                break
    n = buf.pos
    assert n == len(fresh) and n > 20
    assert not np.allclose(buf.rewards[:n, 0], fresh, atol=1e-4)
    assert buf.relabel(new, lmbda) == n
    np.testing.assert_allclose(buf.rewards[:n, 0], fresh, rtol=1e-5, atol=1e-5)
    buf.relabel(None, lmbda)
    np.testing.assert_allclose(buf.rewards[:n, 0], buf.base_rewards[:n, 0])


def test_shaped_sum_masks_invalid_windows() -> None:
    rm = RewardModel(4, seed=0)
    w = np.random.default_rng(0).random((3, 2, 4), dtype=np.float32)
    per = rm.predict(w.reshape(-1, 4)).reshape(3, 2)
    got = shaped_sum(rm, w, np.array([0, 1, 2]))
    np.testing.assert_allclose(got, [0.0, per[1, 0], per[2].sum()], rtol=1e-5, atol=1e-6)


def test_refit_model_is_picked_up_by_the_wrapper() -> None:
    task = get_task("gridworld")
    codec = WindowCodec(task, L_MAX)
    rm = RewardModel(codec.size, seed=0)
    env = ShapedReward(task.make_env(), task, codec, rm, 0.5, seed=0)
    env.reset(seed=0)

    def check() -> None:
        _, r, *_, info = env.step(1)
        n = info["shaping_n"]
        want = info["r_env"] + 0.5 * rm.predict(info["shaping_windows"][:n]).sum()
        assert r == pytest.approx(want, abs=1e-5)

    check()
    before = rm.version
    rm.fit_arrays(np.random.default_rng(0).random((64, codec.size), dtype=np.float32), -np.ones(64, np.float32))
    assert rm.version == before + 1
    check()
    check()
