"""Chunked SB3 DQN: build, train k more steps per iteration, checkpoint model + replay buffer.

SB3 recomputes exploration progress per ``learn`` call against ``num_timesteps_at_start + k``, so ε
would only decay inside the first chunk. ``ChunkEpsilon`` is installed before every chunk (also after a
load) and decays ε from ``exploration_initial_eps`` to ``exploration_final_eps`` over the first
``fraction·k`` steps *of the chunk*, with fraction = max(0.05, 0.8 − 0.01·iteration) (reference code).

Several env processes (``make_train_env(..., n_envs)``). ``n_envs == 1`` is the single-env path, unchanged
(SB3 wraps the env in a DummyVecEnv). With n > 1 a chunk steps n shaped envs in lock-step, one process
each (SubprocVecEnv). Per transition (one step of one sub-env) the learning stays the same; what changes:

- gradient steps: SB3 collects ``train_freq`` vec-steps of n transitions per round, so ``gradient_steps``
  is multiplied by n (:func:`dqn_kwargs_for_envs`): still one update per transition (train_freq = 1).
  They run while the env processes compute the vec-step (``OverlapDQN``, vec_overlap.py: between
  ``step_async`` and ``step_wait``), so the n updates after vec-step t sample the buffer *without* t's n
  transitions (stored after step_wait; plain SB3 and 1 env: with them). The policy that picks the actions
  of t+1 has those updates, as in plain SB3, and the gradient steps and transitions at every rollout start
  (mid-chunk checkpoints) and chunk end are plain SB3's.
- counting: SB3's ``num_timesteps`` grows by n per vec-step, so ``learning_starts`` (random warm-up
  actions, first update), ``ChunkEpsilon`` (decays over the first fraction·k *transitions*) and
  ``ProgressCallback`` (reports transitions) count transitions. ε is updated once per vec-step, and SB3's
  ε-greedy draws one coin per vec-step: all n sub-envs act randomly or all greedily (each transition is
  still random with probability ε).
- chunk length: k is rounded up to a multiple of n (:func:`chunk_transitions`; SB3 stops at the first
  vec-step that reaches k), so a run's chunks start at multiples of that.
- target network: SB3 DQN copies it every ``target_update_interval // n`` vec-steps, i.e. every
  n·(interval // n) transitions: the interval itself when n divides it (50 with n = 2 or 5; 48 with 3, 4).
- replay buffer: SB3 keeps ``buffer_size // n`` rows of n transitions (capacity rounded down to a multiple
  of n), written in vec-step order (the n sub-envs' t-th steps side by side); sampling is uniform over
  transitions; ``buffer_pos`` in meta.json counts rows. A run's n is fixed by its first chunk, since the
  buffer layout depends on it (``load_checkpoint`` refuses another n).
- episodes: n interleaved streams; sub-env i starts each chunk from a seed derived from (run seed, chunk
  seed, i), so sub-envs, chunks and run seeds get distinct seeds (SB3 alone would give run seed + i, which
  run seed + 1 uses too; with 1 env the env restarts from the run seed every chunk, as before).
- shaping: each sub-env has its own ShapedReward with the chunk's R_s (pickled into the process), so the
  wrapper stack, its infos for the replay buffer and its per-episode reset on auto-reset are those of the
  1-env path; during the chunk the R_s term is added by the replay buffer in batches (shaping.py). The env
  processes live for one chunk, which has a fixed R_s.

The same n sub-envs stepped by a DummyVecEnv in one process give the same transitions (tested). A daemonic
process (a Celery prefork pool child) starts the env processes too (env_processes.py). If the main
process is killed, its env processes see their pipes close and exit (tested); the chunk then resumes from
its last mid-chunk checkpoint like a 1-env chunk (chunk_checkpoint.py).
"""
from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from iters.core.env_processes import as_process_parent, join_or_kill
from iters.core.envs.generic import dqn_defaults
from iters.core.reward_model import configure_torch_threads
from iters.core.shaping import ShapedReward, ShapingReplayBuffer, deferred_shaping, window_l
from iters.core.spec import TaskSpec
from iters.core.vec_overlap import OverlapDQN

__all__ = ["DEFAULT_DQN", "dqn_kwargs_for", "ChunkEpsilon", "ProgressCallback", "exploration_fraction",
           "build_model", "use_foreach_optimizer", "train_chunk", "save_checkpoint", "chunk_done",
           "checkpoint_complete", "load_checkpoint", "make_shaped_env", "make_train_env", "dqn_kwargs_for_envs",
           "chunk_transitions", "checkpoint_n_envs", "env_processes", "ENV_START_METHOD"]

# The reference configuration (shared with the task specs) plus the ε bounds the chunk schedule uses.
DEFAULT_DQN: dict[str, Any] = {
    **dqn_defaults(0.98),
    "gradient_steps": 1,
    "exploration_initial_eps": 1.0,
    "exploration_final_eps": 0.05,
}

ProgressFn = Callable[[int, int], Any]


def dqn_kwargs_for(task: TaskSpec, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """DEFAULT_DQN <- task.defaults['dqn'] (and 'gamma') <- overrides."""
    kw = dict(DEFAULT_DQN)
    d = task.defaults or {}
    task_dqn = d.get("dqn") or d.get("dqn_kwargs") or {}
    if "gamma" in d:
        kw["gamma"] = d["gamma"]
    kw.update(task_dqn)
    kw.update(overrides or {})
    return kw


def exploration_fraction(iteration: int) -> float:
    return max(0.05, 0.8 - 0.01 * iteration)


class ChunkEpsilon:
    """ε schedule over one chunk, expressed through SB3's progress_remaining of this learn call."""

    def __init__(self, start_step: int, k: int, fraction: float, eps_init: float, eps_final: float) -> None:
        self.start_step, self.k, self.fraction = int(start_step), int(k), float(fraction)
        self.eps_init, self.eps_final = float(eps_init), float(eps_final)

    def at_chunk_step(self, step: int) -> float:
        prog = step / max(1, self.k)
        if prog >= self.fraction:
            return self.eps_final
        return self.eps_init + prog * (self.eps_final - self.eps_init) / self.fraction

    def __call__(self, progress_remaining: float) -> float:
        total = self.start_step + self.k  # SB3: _total_timesteps for learn(k, reset_num_timesteps=False)
        step = (1.0 - progress_remaining) * total - self.start_step
        return self.at_chunk_step(max(0.0, step))


class ProgressCallback(BaseCallback):
    """Calls ``fn(done, total)`` after the first step (a resumed run shows at once that it trains), each
    time ``done`` passes a multiple of ``every``, and at the end; ``fn`` returning False stops. ``done``
    counts transitions of this learn call (n per vec-step with n envs)."""

    def __init__(self, fn: ProgressFn, total: int, every: int = 500) -> None:
        super().__init__()
        self.fn, self.total, self.every = fn, int(total), max(1, int(every))
        self._start = self._reported = 0

    def _on_training_start(self) -> None:
        self._start, self._reported = int(self.model.num_timesteps), 0

    def _done(self) -> int:
        return int(self.model.num_timesteps) - self._start

    def _on_step(self) -> bool:
        done = self._done()
        if (self._reported == 0 and done > 0) or done // self.every > self._reported // self.every:
            self._reported = done
            return self.fn(min(done, self.total), self.total) is not False
        return True

    def _on_training_end(self) -> None:
        self.fn(min(self._done(), self.total), self.total)


def make_shaped_env(task: TaskSpec, env_kwargs: dict[str, Any] | None, codec: Any, reward_model: Any,
                    lmbda: float, seed: int) -> ShapedReward:
    """task env -> Monitor (episode stats on R_env) -> ShapedReward."""
    env = task.make_env(**{**(task.env_kwargs or {}), **(env_kwargs or {})})
    env = Monitor(env)
    return ShapedReward(env, task, codec, reward_model, lmbda, seed=seed)


# forkserver: children fork from a clean server process (no inherited threads or locks of the caller, e.g.
# a worker's heartbeat thread); the server imports this module and the env's package once, so later chunks
# start their env processes without importing torch/SB3/the simulator again (the process start time per
# chunk is `process_start_s` in bench/results/vec_env_chunk.json).
ENV_START_METHOD = "forkserver"
_preload_set = False


def preload_forkserver(task: TaskSpec, env_kwargs: dict[str, Any] | None) -> None:
    """Before this process's forkserver first starts: preload this module, the unroll (summary.py) and the env's top-level package
    (found from one env built here; the main process builds the same envs for evaluation anyway)."""
    global _preload_set
    if _preload_set:
        return
    probe = task.make_env(**{**(task.env_kwargs or {}), **(env_kwargs or {})})
    package = type(getattr(probe, "unwrapped", probe)).__module__.split(".")[0]
    probe.close()
    multiprocessing.set_forkserver_preload(sorted({__name__, "iters.core.summary", package}))
    _preload_set = True


def _sub_seed(*entropy: int) -> int:
    return int(np.random.SeedSequence([int(e) & 0xFFFFFFFF for e in entropy]).generate_state(1)[0])


class _SubEnvSeed(gym.Wrapper):
    """Sub-env ``index`` of a chunk: SB3 resets it with (run seed + index); mixing in the chunk's seed and the
    index gives each sub-env, chunk and run seed its own episode stream."""

    def __init__(self, env: gym.Env, chunk_seed: int, index: int) -> None:
        super().__init__(env)
        self.chunk_seed, self.index = int(chunk_seed), int(index)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        if seed is not None:
            seed = _sub_seed(seed, self.chunk_seed, self.index)
        return self.env.reset(seed=seed, options=options)


class _SubEnvFactory:
    """Builds sub-env ``index`` (pickled into its process): task env -> seed -> Monitor -> ShapedReward."""

    def __init__(self, task: TaskSpec, env_kwargs: dict[str, Any] | None, l: int, reward_model: Any,
                 lmbda: float, seed: int, index: int) -> None:
        self.task, self.env_kwargs, self.l = task, dict(env_kwargs or {}), int(l)
        self.reward_model, self.lmbda, self.seed, self.index = reward_model, float(lmbda), int(seed), int(index)

    def __call__(self) -> gym.Env:
        env = self.task.make_env(**{**(self.task.env_kwargs or {}), **self.env_kwargs})
        env = Monitor(_SubEnvSeed(env, self.seed, self.index))
        return ShapedReward(env, self.task, self.l, self.reward_model, self.lmbda,
                            seed=_sub_seed(self.seed, self.index, 1))


def make_train_env(task: TaskSpec, env_kwargs: dict[str, Any] | None, codec: Any, reward_model: Any,
                   lmbda: float, seed: int, n_envs: int = 1) -> gym.Env | VecEnv:
    """The chunk's training env: ``make_shaped_env`` for 1 env, else n shaped sub-envs in their own
    processes (see the module docstring); ``seed`` is the chunk's. Close it after the chunk.

    The env processes start by ``ENV_START_METHOD``, which re-imports the caller's main script in each of
    them: a script that trains with n_envs > 1 needs the ``if __name__ == "__main__":`` guard (as with any
    non-fork multiprocessing). The first call sets the process's forkserver preload (``preload_forkserver``).
    """
    n_envs = int(n_envs)
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, not {n_envs}")
    if n_envs == 1:
        return make_shaped_env(task, env_kwargs, codec, reward_model, lmbda, seed)
    fns = [_SubEnvFactory(task, env_kwargs, window_l(codec), reward_model, lmbda, seed, i) for i in range(n_envs)]
    if ENV_START_METHOD == "forkserver":
        preload_forkserver(task, env_kwargs)
    with as_process_parent():  # a Celery pool child is daemonic (env_processes.py)
        return SubprocVecEnv(fns, start_method=ENV_START_METHOD)  # type: ignore[arg-type]


def close_train_env(env: gym.Env | VecEnv, failed: bool = False) -> None:
    """Close a chunk's env. After an error (``failed``) its env processes are stopped rather than asked to
    close: one may be blocked sending an answer that will never be read (an exception while another
    process's answer was unpickled), and SB3's ``close`` would then wait for it forever."""
    if not (failed and isinstance(env, SubprocVecEnv)) or env.closed:
        env.close()
        return
    for proc in env.processes:
        proc.terminate()
    join_or_kill(env.processes, env.remotes, timeout=5)
    env.closed = True


def env_processes(env: gym.Env | VecEnv) -> int:
    """How many processes of their own step the chunk's envs (0: they step in this process)."""
    return int(env.num_envs) if isinstance(env, SubprocVecEnv) else 0


def _buffer_kwargs(env: gym.Env | VecEnv, task: TaskSpec) -> dict[str, Any]:
    if isinstance(env, VecEnv):
        if env.env_is_wrapped(ShapedReward)[0]:
            l = int(env.get_attr("l", [0])[0])
            return {"window_count": l, "window_size": task.window_size(l)}
        return {"window_count": 1, "window_size": 1}
    sw = env
    while not isinstance(sw, ShapedReward) and hasattr(sw, "env"):
        sw = sw.env
    if isinstance(sw, ShapedReward):
        return {"window_count": sw.l, "window_size": sw.enc.size}
    return {"window_count": 1, "window_size": 1}


def use_foreach_optimizer(model: DQN) -> DQN:
    """Switch the policy's optimizer to torch's multi-tensor (foreach) update.

    torch takes that path by default only for GPU tensors; on the CPU Adam then updates parameter by
    parameter. The foreach update is bitwise the same (tests/core/test_training.py) and a little faster
    per chunk (bench/results/adam_foreach.json). Set on the optimizer, not in the DQN kwargs, so cache keys and
    old checkpoints are unaffected (a loaded optimizer state brings back its saved ``foreach``).
    """
    for group in model.policy.optimizer.param_groups:
        if "foreach" in group:
            group["foreach"] = True
    return model


def dqn_kwargs_for_envs(kw: dict[str, Any], n_envs: int) -> dict[str, Any]:
    """DQN kwargs for n envs with the updates per transition of 1 env: ``gradient_steps`` × n
    (train_freq counts vec-steps of n transitions; -1 already means "one per transition collected")."""
    if n_envs == 1:
        return kw
    tf = kw.get("train_freq", 4)
    if isinstance(tf, (tuple, list)) and str(tf[1]).lower().endswith("episode"):
        raise ValueError(f"train_freq {tf!r} counts episodes: SB3 supports that with one env only")
    kw = dict(kw)
    gs = int(kw.get("gradient_steps", 1))
    if gs > 0:
        kw["gradient_steps"] = gs * int(n_envs)
    return kw


def chunk_transitions(k: int, n_envs: int) -> int:
    """The transitions a chunk of k steps takes with n envs: k rounded up to a multiple of n."""
    n = max(1, int(n_envs))
    return -(-int(k) // n) * n


def build_model(task: TaskSpec, env: gym.Env | VecEnv, seed: int, dqn_kwargs: dict[str, Any] | None = None,
                threads: int = 1, relabelling: bool = True) -> DQN:
    """A fresh DQN with the ShapingReplayBuffer (so stored rewards can be relabelled); ``relabelling=False``
    keeps SB3's plain ReplayBuffer (the unshaped arm of the overhead benches). ``env`` may be a VecEnv of
    n envs (``make_train_env``): the gradient steps are scaled by n (``dqn_kwargs_for_envs``) and run while
    the envs step (``OverlapDQN``, vec_overlap.py; with 1 env it is SB3's DQN as is)."""
    configure_torch_threads(threads)
    kw = dqn_kwargs_for_envs(dqn_kwargs_for(task, dqn_kwargs), env.num_envs if isinstance(env, VecEnv) else 1)
    kw.setdefault("exploration_fraction", exploration_fraction(1))
    if relabelling:
        kw.update(replay_buffer_class=ShapingReplayBuffer, replay_buffer_kwargs=_buffer_kwargs(env, task))
    return use_foreach_optimizer(OverlapDQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kw))


def train_chunk(model: DQN, k: int, iteration: int, callback: BaseCallback | None = None, done: int = 0) -> DQN:
    """Train a chunk of ``k`` transitions (rounded up to a multiple of the model's n envs) with this chunk's ε
    schedule (installed here, after any load); ``done`` of them were trained already (a chunk resumed from
    its mid-chunk checkpoint, see chunk_checkpoint.py)."""
    k = chunk_transitions(k, model.n_envs)
    frac = exploration_fraction(iteration)
    model.exploration_fraction = frac
    model.exploration_schedule = ChunkEpsilon(model.num_timesteps - int(done), k, frac,
                                              model.exploration_initial_eps, model.exploration_final_eps)
    if not getattr(model, "_custom_logger", False):  # else SB3 makes an empty /tmp/SB3-<time> dir per learn
        model.set_logger(Logger(folder=None, output_formats=[]))
    with deferred_shaping(model):
        model.learn(int(k) - int(done), reset_num_timesteps=False, callback=callback, progress_bar=False)
    return model


def save_checkpoint(model: DQN, path: str | Path, meta: dict[str, Any] | None = None) -> Path:
    """Write ``path/`` = model.zip + replay_buffer.pkl + meta.json atomically (tmp dir + os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}-"))
    try:
        model.save(tmp / "model.zip")
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
        info = {"num_timesteps": int(model.num_timesteps), "buffer_pos": int(model.replay_buffer.pos),
                "buffer_full": bool(model.replay_buffer.full), "n_envs": int(model.n_envs), **(meta or {})}
        (tmp / "meta.json").write_text(json.dumps(info, indent=1))
        if path.exists():  # idempotent re-save of the same iteration
            old = path.with_name(f".{path.name}-old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return path


def chunk_done(path: str | Path) -> bool:
    """The chunk finished: its meta.json is written last, atomically with the model (the model itself may
    have been left out of a run archive, see run_archive.py, since its results are cached)."""
    return (Path(path) / "meta.json").exists()


def checkpoint_complete(path: str | Path) -> bool:
    """The chunk finished and was saved (its replay buffer may since have been pruned, see loop.py)."""
    p = Path(path)
    return (p / "meta.json").exists() and (p / "model.zip").exists()


def checkpoint_n_envs(path: str | Path) -> int:
    """The number of envs a checkpoint was trained with (1 for checkpoints from before it was recorded)."""
    meta = Path(path) / "meta.json"
    return int(json.loads(meta.read_text()).get("n_envs", 1)) if meta.exists() else 1


def load_checkpoint(path: str | Path, env: gym.Env | VecEnv, threads: int = 1) -> DQN:
    """DQN + its replay buffer back from ``save_checkpoint`` (new env attached, episode restarts).
    ``env`` must have as many envs as the checkpoint (the replay buffer's layout depends on it)."""
    configure_torch_threads(threads)
    path = Path(path)
    if not (path / "replay_buffer.pkl").exists():
        raise FileNotFoundError(f"{path} has no replay buffer (pruned?): cannot resume training from it")
    want, got = checkpoint_n_envs(path), (env.num_envs if isinstance(env, VecEnv) else 1)
    if want != got:
        raise ValueError(f"{path} was trained with {want} env(s); resume it with n_envs={want}, not {got}")
    model = OverlapDQN.load(path / "model.zip", env=env, device="cpu")
    model.load_replay_buffer(path / "replay_buffer.pkl")
    return use_foreach_optimizer(model)
