"""Reward shaping in the env stack (paper §3.4) and a replay buffer that can relabel stale rewards.

``ShapedReward`` gives r_t = R_env + λ·Σ_{L=1..min(l,t+1)} R_s(window of length L ending at step t).
The l suffix windows of a step are written into a preallocated (l, size) array by fancy indexing
into a small rolling history (no per-window Python loop) and scored in one batched forward pass
(``RewardModel.fast_forward``: numpy on a snapshot of the torch weights, no autograd).

Window layout (docs/ARCHITECTURE.md): ``[s_0..s_{L-1}, s_L, pad states ×(l-L) | a_0..a_{L-1},
pad actions ×(l-L) | L]``. Padding is drawn within the feature bounds from a pre-sampled pool.

``ShapingReplayBuffer`` (SB3 ``replay_buffer_class``) keeps R_env and the windows of each stored
transition so that ``relabel(reward_model, lmbda)`` recomputes every stored reward in one batched
pass when R_s changes (otherwise the buffer holds rewards shaped by an outdated R_s).

During a chunk (``deferred_shaping``) the wrapper leaves the R_s term to the buffer: the env step returns
R_env, and the buffer shapes its new rows in one batched forward just before a sampled batch would read
one of them (or once ``DEFER_ROWS`` are waiting). Every reward DQN learns from is the same as the wrapper
would have given; one forward of a few hundred rows replaces a forward of l rows per step, which was most
of the shaping's cost per step (bench/shaping_overhead.py).
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Iterator, SupportsFloat

import gymnasium as gym
import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from iters.core.encoding import random_states
from iters.core.reward_model import RewardModel
from iters.core.spec import TaskSpec

__all__ = ["SuffixWindows", "ShapedReward", "ShapingReplayBuffer", "deferred_shaping", "shaped_sum",
           "trajectory_shaping", "window_l"]

INFO_WINDOWS = "shaping_windows"
INFO_N = "shaping_n"
INFO_DEFERRED = "shaping_deferred"
#: rows a deferring buffer lets wait at most before it shapes them
DEFER_ROWS = 64


def window_l(codec: Any) -> int:
    """The maximum mark length l of a WindowCodec (or an int)."""
    if isinstance(codec, (int, np.integer)):
        return int(codec)
    return int(getattr(codec, "l"))


class SuffixWindows:
    """Incremental encoder of the l suffix windows ending at the current step.

    This keeps only a rolling history of
    l+1 states and always fills all l rows (rows ≥ n_valid are masked), and it refreshes the padding
    every step from a pool drawn once with ``encoding.random_states`` (same bounds convention).
    """

    def __init__(self, task: TaskSpec, l: int, seed: int = 0, pool: int = 2048) -> None:
        self.l, self.d = int(l), task.n_features
        self.size = task.window_size(self.l)
        l, d = self.l, self.d
        rng = np.random.default_rng(seed)
        # rolling source arrays: rows 0..l = last l+1 states, rows l+1..2l+1 = padding
        self.src_s = np.zeros((2 * l + 2, d), dtype=np.float32)
        self.src_a = np.zeros(2 * l, dtype=np.float32)
        lengths = np.arange(1, l + 1)[:, None]
        j = np.arange(l + 1)[None, :]
        self.idx_s = np.where(j <= lengths, l - lengths + j, l + 1 + j)  # (l, l+1)
        ja = np.arange(l)[None, :]
        self.idx_a = np.where(ja < lengths, l - lengths + ja, l + ja)  # (l, l)
        self.pad_s = random_states((pool, l + 1), task.lows, task.highs, task.discrete_mask, rng)
        self.pad_a = rng.integers(0, task.n_actions, size=(pool, l)).astype(np.float32)
        self.pool, self.k = pool, 0
        self.out = np.zeros((l, self.size), dtype=np.float32)
        self.out[:, -1] = np.arange(1, l + 1)
        self.s_end = (l + 1) * d
        self.t = 0

    def reset(self, state: np.ndarray) -> None:
        self.src_s[: self.l + 1] = 0.0
        self.src_a[: self.l] = 0.0
        self.src_s[self.l] = state
        self.t = 0

    def step(self, action: int, next_state: np.ndarray) -> int:
        """Record (a_t, s_{t+1}); fill ``self.out`` with the l windows; return how many are valid."""
        l = self.l
        s, a = self.src_s, self.src_a
        s[:l] = s[1 : l + 1]
        s[l] = next_state
        a[: l - 1] = a[1:l]
        a[l - 1] = action
        self.k = (self.k + 1) % self.pool
        s[l + 1 :] = self.pad_s[self.k]
        a[l:] = self.pad_a[self.k]
        out = self.out
        out[:, : self.s_end] = s[self.idx_s].reshape(l, -1)
        out[:, self.s_end : self.s_end + l] = a[self.idx_a]
        self.t += 1
        return min(l, self.t)


def shaped_sum(reward_model: RewardModel | None, windows: np.ndarray, n_valid: np.ndarray) -> np.ndarray:
    """Σ_{L ≤ n} R_s over windows (N, l, size) with n_valid (N,) -> (N,), batched."""
    n, l = windows.shape[0], windows.shape[1]
    if reward_model is None or n == 0:
        return np.zeros(n, dtype=np.float32)
    out = np.empty(n, dtype=np.float32)
    mask_all = np.arange(l)[None, :] < np.asarray(n_valid).reshape(-1, 1)
    chunk = max(1, 65536 // l)
    for s in range(0, n, chunk):
        w = windows[s : s + chunk]
        r = reward_model.predict(w.reshape(-1, w.shape[-1])).reshape(w.shape[0], l)
        out[s : s + chunk] = (r * mask_all[s : s + chunk]).sum(axis=1)
    return out


def trajectory_shaping(task: TaskSpec, l: int, reward_model: RewardModel | None, lmbda: float, states: np.ndarray,
                       actions: np.ndarray, seed: int = 0) -> np.ndarray:
    """λ·Σ_L R_s per step of one recorded trajectory (states (T+1, d), actions (T,)), as the wrapper shapes it."""
    T = len(actions)
    if T == 0:
        return np.zeros(0, dtype=np.float32)
    enc = SuffixWindows(task, l, seed=seed)
    enc.reset(states[0])
    windows = np.empty((T, enc.l, enc.size), dtype=np.float32)
    valid = np.empty(T, dtype=np.int64)
    for j in range(T):
        valid[j] = enc.step(int(actions[j]), states[j + 1])
        windows[j] = enc.out
    return lmbda * shaped_sum(reward_model, windows, valid).astype(np.float64)


class ShapedReward(gym.Wrapper):
    """reward = R_env + λ·Σ R_s(suffix windows); R_s ≡ 0 when ``reward_model`` is None.

    ``info`` gets ``r_env``, ``r_shaping`` (λ·Σ R_s), ``shaping_windows`` (l, size) and ``shaping_n``.
    """

    def __init__(self, env: gym.Env, task: TaskSpec, codec: Any, reward_model: RewardModel | None = None,
                 lmbda: float = 0.0, seed: int = 0, store_windows: bool = True) -> None:
        super().__init__(env)
        self.task = task
        self.l = window_l(codec)
        self.enc = SuffixWindows(task, self.l, seed=seed)
        self.store_windows = store_windows
        self.defer = False  # set by ``deferred_shaping``: the replay buffer adds the R_s term
        self.set_reward_model(reward_model, lmbda)

    def set_reward_model(self, reward_model: RewardModel | None, lmbda: float) -> None:
        self.reward_model = reward_model
        self.lmbda = float(lmbda)
        self._fwd: Any = None
        self._fwd_version = -1

    def _shaping(self, n: int) -> float:
        rm = self.reward_model
        if rm is None or self.lmbda == 0.0:
            return 0.0
        if rm.version != self._fwd_version:  # weights changed (refit): new snapshot
            self._fwd, self._fwd_version = rm.fast_forward(self.l), rm.version
        return self.lmbda * float(self._fwd(self.enc.out)[:n].sum())

    def _state(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        st = info.get("state")
        return np.asarray(st if st is not None else self.task.state_of(obs), dtype=np.float32)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.enc.reset(self._state(obs, info))
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, r_env, terminated, truncated, info = self.env.step(action)
        n = self.enc.step(int(action), self._state(obs, info))
        info["r_env"] = float(r_env)
        if self.store_windows:
            info[INFO_WINDOWS] = self.enc.out.copy()
            info[INFO_N] = n
        if self.defer and self.store_windows:
            info[INFO_DEFERRED] = True
            return obs, float(r_env), terminated, truncated, info
        shaping = self._shaping(n)
        info["r_shaping"] = shaping
        return obs, float(r_env) + shaping, terminated, truncated, info


class ShapingReplayBuffer(ReplayBuffer):
    """SB3 ReplayBuffer that also stores R_env and the shaping windows, for ``relabel``."""

    def __init__(self, buffer_size: int, observation_space: Any, action_space: Any, device: Any = "auto",
                 n_envs: int = 1, optimize_memory_usage: bool = False, handle_timeout_termination: bool = True,
                 window_count: int = 1, window_size: int = 1) -> None:
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination)
        self.window_count, self.window_size = int(window_count), int(window_size)
        self.base_rewards = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.windows = np.zeros((self.buffer_size, self.n_envs, self.window_count, self.window_size),
                                dtype=np.float32)
        self.n_valid = np.zeros((self.buffer_size, self.n_envs), dtype=np.int16)
        self._shaper: tuple[RewardModel, float] | None = None  # (R_s, λ) while deferring
        self._pending: list[int] = []  # rows whose rewards still lack the R_s term
        self._pending_mask = np.zeros(self.buffer_size, dtype=bool)  # the same rows, for the check per batch

    def __getstate__(self) -> dict[str, Any]:
        """Pickled (``save_replay_buffer``) with every reward complete and without the R_s."""
        self.flush()
        state = dict(self.__dict__)
        state["_shaper"], state["_pending"] = None, []
        state.pop("_pending_mask")  # all False after the flush: rebuilt on load
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state.setdefault("_shaper", None)
        state.setdefault("_pending", [])
        self.__dict__.update(state)
        self._pending_mask = np.zeros(self.buffer_size, dtype=bool)

    def defer(self, reward_model: RewardModel | None, lmbda: float) -> None:
        """Shape the rows added from now on with (R_s, λ), in batches; ``None`` ends it (after a flush)."""
        self.flush()
        self._shaper = None if reward_model is None else (reward_model, float(lmbda))

    def flush(self) -> None:
        """Add the R_s term to the rows still waiting for it (one batched forward)."""
        if not self._pending:
            return
        if self._shaper is None:
            raise RuntimeError("rows wait for their R_s term, but the buffer has no R_s to shape them with")
        rm, lmbda = self._shaper
        rows = np.asarray(self._pending, dtype=np.int64)
        self._pending = []
        self._pending_mask[rows] = False
        w = self.windows[rows].reshape(-1, self.window_count, self.window_size)
        s = shaped_sum(rm, w, self.n_valid[rows].reshape(-1)).reshape(len(rows), self.n_envs)
        self.rewards[rows] = self.base_rewards[rows] + np.float32(lmbda) * s

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> Any:
        if self._pending and (len(self._pending) >= DEFER_ROWS or self._pending_mask[batch_inds].any()):
            self.flush()
        return super()._get_samples(batch_inds, env)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
            done: np.ndarray, infos: list[dict[str, Any]]) -> None:
        pos = self.pos
        if infos and infos[0].get(INFO_DEFERRED):
            if self._shaper is None:
                raise RuntimeError("the env left the R_s term to the replay buffer, which has no R_s: "
                                   "train inside deferred_shaping()")
            self._pending.append(pos)
            self._pending_mask[pos] = True
        for e, info in enumerate(infos):
            self.base_rewards[pos, e] = info.get("r_env", reward[e])
            w = info.get(INFO_WINDOWS)
            if w is not None:
                self.windows[pos, e] = w
                self.n_valid[pos, e] = info[INFO_N]
            else:
                self.n_valid[pos, e] = 0
        super().add(obs, next_obs, action, reward, done, infos)

    def filled(self) -> int:
        return self.buffer_size if self.full else self.pos

    def relabel(self, reward_model: RewardModel | None, lmbda: float) -> int:
        """rewards = R_env + λ·Σ R_s over every stored transition; returns how many were relabelled."""
        n = self.filled()
        self._pending = []  # every row is recomputed below
        self._pending_mask[:] = False
        if n == 0:
            return 0
        base = self.base_rewards[:n].reshape(-1)
        if reward_model is None or lmbda == 0.0:
            self.rewards[:n] = base.reshape(n, self.n_envs)
            return n * self.n_envs
        w = self.windows[:n].reshape(-1, self.window_count, self.window_size)
        s = shaped_sum(reward_model, w, self.n_valid[:n].reshape(-1))
        self.rewards[:n] = (base + np.float32(lmbda) * s).reshape(n, self.n_envs)
        return n * self.n_envs


@contextmanager
def deferred_shaping(model: Any) -> Iterator[None]:
    """While training ``model`` (an SB3 off-policy model with a ``ShapingReplayBuffer``): its env's steps
    return R_env and the buffer adds λ·Σ R_s to its new rows in batches (module docstring). A no-op for
    any other buffer or env. The buffer's rewards are complete again on exit."""
    buf, env = getattr(model, "replay_buffer", None), model.get_env()
    if not isinstance(buf, ShapingReplayBuffer) or env is None or not env.env_is_wrapped(ShapedReward)[0]:
        yield
        return
    rm, lmbda = env.get_attr("reward_model", [0])[0], float(env.get_attr("lmbda", [0])[0])
    if rm is None or lmbda == 0.0:
        yield
        return
    buf.defer(rm, lmbda)
    env.set_attr("defer", True)
    try:
        yield
    finally:
        env.set_attr("defer", False)
        buf.defer(None, 0.0)
