"""The ITERS loop as idempotent steps over a work directory, plus the headless ``run_iters``.

Each step reads what earlier steps wrote and writes its own artifacts atomically, returning the
stored result if it already ran, so the worker can call them one by one (and again after a crash).
The work directory's layout is :class:`iters.core.run_dir.RunDir`:

    workdir/config.json
    workdir/feedback/iter_0/buffer.npz        B⁽⁰⁾ (init_run)
    workdir/ckpt/iter_<i>/                    DQN + replay buffer after chunk i (train_chunk)
    workdir/summary/iter_<i>.pkl              top-m trajectories (summarize)
    workdir/eval/iter_<i>.json                evaluation (evaluate)
    workdir/feedback/iter_<i>/{buffer.npz, rs.pt, rs.json, result.json}   after the feedback of iteration i
                                              (rs.json: the window layout R_s expects, see core.artifacts)

With ``prune`` (default) the replay buffer of checkpoint i-2 and the feedback buffer of iteration i-2
are deleted once i is written (≈ 13 MB and 5–100 MB each), since only the previous ones are read again.

Chunk i trains on R_env + λ·R_s with the R_s fitted after iteration i-1's feedback (none for i = 1).
With ``relabel`` on, the stored rewards of the reloaded replay buffer are recomputed with that R_s first.
"""
from __future__ import annotations

import contextlib
import json
import logging
import pickle
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
from stable_baselines3.common.callbacks import CallbackList

from iters.core.artifacts import reward_model_manifest
from iters.core.atomic import atomic_write, dir_lock
from iters.core.augment import augment_marks
from iters.core.buffer import FeedbackBuffer
from iters.core.cpus import usable_cpus
from iters.core.encoding import WindowCodec
from iters.core.marks import Mark, marks_on
from iters.core.envs.registry import get_task
from iters.core.evaluation import evaluate_policy
from iters.core.params import RunParams, resolve_params
from iters.core.reward_model import RefitPlan, RewardModel, configure_torch_threads, new_reward_model, refit_threads
from iters.core.run_dir import RunDir
from iters.core.spec import MarkSpec, TaskSpec, Trajectory
from iters.core.summary import random_act, policy_act, summarize as summarize_policy, unroll
from iters.core import chunk_checkpoint, run_tensorboard, training

__all__ = ["RunConfig", "Mark", "init_run", "train_chunk", "summarize", "evaluate", "apply_feedback",
           "run_iters", "iteration_row"]

log = logging.getLogger("iters.core")
ProgressFn = Callable[[int, int], Any]


class RunConfig(RunParams):
    """One ITERS run: its :class:`~iters.core.params.RunParams` plus where its files go and how many
    threads it may use (nothing that changes what it learns). ``None`` parameters take the task's
    defaults (see :meth:`resolved`)."""

    workdir: str
    artifacts: str | None = None  # shared cache (baselines); default workdir/artifacts
    threads: int = 1
    # torch threads of the R_s refit (bitwise the same result for any number); None: every CPU this
    # process may use while they are idle, else 1 (reward_model.refit_threads)
    fit_threads: int | None = None
    prune: bool = True  # drop replay buffers / feedback buffers older than the previous iteration
    # a chunk saves a mid-chunk checkpoint so that a stop redoes at most this many transitions (0: never)
    checkpoint_every: int = chunk_checkpoint.DEFAULT_EVERY

    def resolved(self, task: TaskSpec | None = None) -> "RunConfig":
        c = resolve_params(self, task)
        return c if c.artifacts else c.replace(artifacts=str(Path(self.workdir) / "artifacts"))


# --------------------------------------------------------------------------- helpers
def _cfg(cfg: RunConfig) -> tuple[RunConfig, TaskSpec, WindowCodec, Path]:
    c = cfg.resolved()
    task = get_task(c.env)
    return c, task, WindowCodec(task, c.l), Path(c.workdir)


def _write_json(path: Path, obj: Any) -> None:
    atomic_write(path, json.dumps(obj, indent=1, default=_json_default))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _ckpt(wd: Path, i: int) -> Path:
    return RunDir(wd).checkpoint(i)


def _fb(wd: Path, i: int) -> Path:
    return RunDir(wd).feedback(i)


def _reward_model_before(wd: Path, i: int) -> RewardModel | None:
    """R_s in force for chunk i: the latest one saved by the feedback of an iteration < i."""
    for j in range(i - 1, 0, -1):
        p = _fb(wd, j) / "rs.pt"
        if p.exists():
            return RewardModel.load(p)
    return None


def reward_model_in_force(cfg: RunConfig, i: int) -> RewardModel | None:
    """R_s that chunk i trains with (the latest one fitted by the feedback of an iteration < i); None
    before any feedback was learned. ``i + 1`` gives the R_s after iteration i's feedback."""
    return _reward_model_before(Path(cfg.resolved().workdir), i)


def _phase(progress: PhaseFn | None, phase: str) -> Callable[[int, int], Any] | None:
    return None if progress is None else (lambda done, total: progress(phase, int(done), int(total)))


def _seed(c: RunConfig, i: int, salt: int) -> int:
    return int(c.seed) * 1_000_003 + i * 1009 + salt


def unroll_processes(c: RunConfig) -> int:
    """Env processes of a run's unrolls (B⁽⁰⁾, summary, evaluation): as many as its chunks step in, at most
    one per usable CPU (the policy runs in this process). The trajectories do not depend on it."""
    return max(1, min(int(c.n_envs or 1), usable_cpus()))


# --------------------------------------------------------------------------- steps
#: ``progress(phase, done, total)``: what a step is doing (a phase of ``iters.core.activity.PHASES``) and
#: how far it is
PhaseFn = Callable[[str, int, int], Any]


def init_run(cfg: RunConfig, progress: PhaseFn | None = None) -> dict[str, Any]:
    """Write config.json and B⁽⁰⁾: windows of ``b0_episodes`` episodes of the b0 policy (M = 0); reports
    ``b0_policy`` (M_env's training steps, with ``b0_policy = m_env``) and ``b0`` (episodes unrolled)."""
    c, task, codec, wd = _cfg(cfg)
    path = _fb(wd, 0) / "buffer.npz"
    if path.exists():
        return json.loads((_fb(wd, 0) / "result.json").read_text())
    t0 = time.perf_counter()
    wd.mkdir(parents=True, exist_ok=True)
    _write_json(RunDir(wd).config, cfg.model_dump())
    if c.b0_policy == "m_env":
        from iters.core.baselines import baseline_model_path, train_baseline
        from stable_baselines3 import DQN
        train_baseline(task, "env", c.env_kwargs, c.seed, c.k, c.n, c.artifacts, c.dqn, c.eval_episodes,
                       progress=_phase(progress, "b0_policy"))
        m_env = baseline_model_path(c.artifacts, "env", task, c.env_kwargs, c.seed, c.k, c.n, c.dqn, c.eval_episodes)
        act = policy_act(DQN.load(m_env, device="cpu"), deterministic=False)
    else:
        act = random_act(task.n_actions, _seed(c, 0, 1))
    trajs = unroll(task, c.env_kwargs, act, c.b0_episodes, _seed(c, 0, 2), codec, record_frames=False,
                   progress=_phase(progress, "b0"), processes=unroll_processes(c))
    rng = np.random.default_rng(_seed(c, 0, 3))
    lengths = None if c.b0_windows == "all" else [c.l]
    windows = np.concatenate([codec.trajectory_windows(t, rng, lengths) for t in trajs]) if trajs else \
        np.empty((0, codec.size), np.float32)
    buf = FeedbackBuffer(codec, rule_scope=c.rule_scope)
    buf.add_initial(windows)
    res = {"iteration": 0, "buffer_size": len(buf), "b0_episodes": len(trajs), "b0_policy": c.b0_policy,
           "b0_windows": c.b0_windows,
           "seconds": time.perf_counter() - t0}
    buf.save(path)
    _write_json(_fb(wd, 0) / "result.json", res)
    return res


def train_chunk(cfg: RunConfig, i: int, progress_cb: ProgressFn | None = None,
                progress_every: int = 500) -> dict[str, Any]:
    """Train chunk i (k transitions, rounded up to a multiple of n_envs) from checkpoint i-1 on the shaped
    reward, or on from its mid-chunk checkpoint (``ckpt/partial_<i>``, saved every ``checkpoint_every``
    transitions); checkpoint i (its meta.json records n_envs and ``resumed_at``, the transitions restored)."""
    c, task, codec, wd = _cfg(cfg)
    out = _ckpt(wd, i)
    partial = chunk_checkpoint.partial_path(wd, i)
    if training.chunk_done(out):
        chunk_checkpoint.discard(partial)  # left by a stop between the final save and its removal
        return json.loads((out / "meta.json").read_text())
    if i > 1 and not training.checkpoint_complete(_ckpt(wd, i - 1)):
        raise RuntimeError(f"chunk {i} needs the checkpoint of chunk {i - 1} in {wd}")
    chunk_checkpoint.discard_stale(wd, i)
    t0 = time.perf_counter()
    rs = _reward_model_before(wd, i)
    # the replay buffer's layout depends on n_envs: later chunks keep the first chunk's
    n_envs = chunk_checkpoint.partial_n_envs(partial) or (
        c.n_envs if i == 1 else training.checkpoint_n_envs(_ckpt(wd, i - 1)))
    env = training.make_train_env(task, c.env_kwargs, codec, rs, c.lmbda, seed=_seed(c, i, 4), n_envs=n_envs)
    failed = True
    try:
        model, done, relabelled = _chunk_model(c, task, env, wd, i, rs)
        run_tensorboard.attach_sb3_logger(model, wd)
        k = training.chunk_transitions(c.k, n_envs)
        start_steps = int(model.num_timesteps) - done
        cbs: list[Any] = [chunk_checkpoint.MidChunkCheckpoint(partial, c.checkpoint_every, start_steps, done,
                                                              {"iteration": i, "relabelled": relabelled})]
        if progress_cb:
            cbs.append(training.ProgressCallback(lambda d, _t: progress_cb(done + d, k), k - done, progress_every))
        training.train_chunk(model, k, i, CallbackList(cbs), done=done)
        run_tensorboard.close_sb3_logger(model)
        failed = False
    finally:
        training.close_train_env(env, failed)
    meta = {"iteration": i, "start_steps": start_steps, "relabelled": relabelled, "resumed_at": done,
            "shaped": rs is not None, "train_seconds": time.perf_counter() - t0,
            "exploration_fraction": training.exploration_fraction(i), "env_processes": training.env_processes(env)}
    training.save_checkpoint(model, out, meta)
    chunk_checkpoint.discard(partial)
    if c.prune and i >= 3:  # chunk i+1 needs only checkpoint i; keep i-1 too for safety
        (_ckpt(wd, i - 2) / "replay_buffer.pkl").unlink(missing_ok=True)
    return json.loads((out / "meta.json").read_text())


def _chunk_model(c: RunConfig, task: TaskSpec, env: Any, wd: Path, i: int, rs: RewardModel | None
                 ) -> tuple[Any, int, int]:
    """Chunk i's model on ``env``: from its mid-chunk checkpoint if it has a usable one, else new (i = 1)
    or from checkpoint i-1 with its replay buffer relabelled. Returns (model, transitions done, relabelled)."""
    partial = chunk_checkpoint.partial_path(wd, i)
    try:
        resumed = chunk_checkpoint.resume(partial, env, threads=c.threads)
    except Exception:  # e.g. written by another SB3 version: the chunk starts over, as without it
        log.warning("chunk %s: mid-chunk checkpoint %s cannot be used; the chunk starts over", i, partial,
                    exc_info=True)
        chunk_checkpoint.discard(partial)
        resumed = None
    if resumed is not None:
        log.info("chunk %s resumes at transition %s of its mid-chunk checkpoint", i, resumed.done)
        return resumed.model, resumed.done, int(resumed.meta.get("relabelled", 0))
    if i == 1:
        return training.build_model(task, env, c.seed, c.dqn, threads=c.threads), 0, 0
    model = training.load_checkpoint(_ckpt(wd, i - 1), env, threads=c.threads)
    # the feedback of iteration i-1 refitted no R_s: the stored rewards are those of R_s in force already
    if not c.relabel or not (_fb(wd, i - 1) / "rs.pt").exists():
        return model, 0, 0
    return model, 0, model.replay_buffer.relabel(rs, c.lmbda)


def _load_model(c: RunConfig, wd: Path, i: int) -> Any:
    from stable_baselines3 import DQN
    configure_torch_threads(c.threads)
    path = _ckpt(wd, i) / "model.zip"
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing (left out of a run archive?): the summary and evaluation of "
                                f"iteration {i} cannot be recomputed without it")
    return DQN.load(path, device="cpu")


def summarize(cfg: RunConfig, i: int, progress: PhaseFn | None = None) -> list[Trajectory]:
    """Top-m of ``summary_episodes`` episodes of policy i by training return (cached); reports ``summary``."""
    c, task, codec, wd = _cfg(cfg)
    path = RunDir(wd).summary(i)
    if path.exists():
        return pickle.loads(path.read_bytes())
    model = _load_model(c, wd, i)
    trajs = summarize_policy(task, c.env_kwargs, model, c.m, c.summary_episodes, _seed(c, i, 5), codec,
                             _reward_model_before(wd, i), c.lmbda, deterministic=c.deterministic_summary,
                             progress=_phase(progress, "summary"), processes=unroll_processes(c))
    atomic_write(path, pickle.dumps(trajs))
    return trajs


def evaluate(cfg: RunConfig, i: int, progress: PhaseFn | None = None) -> dict[str, Any]:
    """Mean R_env, R_true and task metrics of policy i over ``eval_episodes`` fixed-seed episodes (cached);
    reports ``evaluating``."""
    c, task, codec, wd = _cfg(cfg)
    path = RunDir(wd).evaluation(i)
    if path.exists():
        return json.loads(path.read_text())
    t0 = time.perf_counter()
    res = {"iteration": i, **evaluate_policy(task, c.env_kwargs, _load_model(c, wd, i), c.eval_episodes, c.seed,
                                             progress=_phase(progress, "evaluating"),
                                             processes=unroll_processes(c))}
    res["eval_seconds"] = time.perf_counter() - t0
    _write_json(path, res)
    run_tensorboard.log_evaluation(wd, i, res)
    return res


def apply_feedback(cfg: RunConfig, i: int, marks: Sequence[Mark], progress: PhaseFn | None = None) -> dict[str, Any]:
    """Augment each mark p times, update B/M (Algorithm 1), retrain R_s; returns what was learned. Reports
    ``augmenting`` (before the marks are augmented) and ``fitting`` (R_s's epochs)."""
    c, task, codec, wd = _cfg(cfg)
    out = _fb(wd, i)
    if (out / "result.json").exists():
        return json.loads((out / "result.json").read_text())
    prev = i - 1
    if not (_fb(wd, prev) / "buffer.npz").exists():
        raise RuntimeError(f"no feedback buffer of iteration {prev} in {wd}: "
                           f"{'call init_run first' if prev == 0 else 'apply the feedback of iteration %d first' % prev}")
    t0 = time.perf_counter()
    buf = FeedbackBuffer.load(_fb(wd, prev) / "buffer.npz", codec)
    if progress is not None:
        progress("augmenting", 0, len(marks))
    aug = _augment(c, codec, i, marks)  # MarkRejected: a mark's index
    t_aug = time.perf_counter()
    stats = buf.add_iteration(aug) if aug else {"matched": 0, "new": 0, "mark_counts": [], "matched_per_mark": [],
                                                 "size": len(buf)}
    t_buf = time.perf_counter()
    res: dict[str, Any] = {"iteration": i, "marks": len(marks), "buffer_size": len(buf), **{
        k: v for k, v in stats.items() if k != "size"}}
    rs = _reward_model_before(wd, i)
    if aug:
        if rs is None:
            rs = new_reward_model(codec.size, c.rs_fit, c.seed, codec.bounds() if c.rs_scale_inputs else None)
        res["fit_threads"] = configure_torch_threads(refit_threads(c.fit_threads))
        try:
            fit = rs.fit(buf, changed=buf.last_changed if c.rs_fit == "incremental" else None,
                         plan=RefitPlan(max_epochs=c.rs_max_epochs, rehearsal=c.rs_rehearsal),
                         on_epoch=_phase(progress, "fitting"))
        finally:
            configure_torch_threads(c.threads)
        res.update({k: v for k, v in fit.items() if k != "val_history"})
        res["rs_fit"] = c.rs_fit
        keys = np.stack([a.key_window for a in aug])
        res["rs_marked_mean"] = float(rs.predict(keys).mean())
        # R_s over each mark's augmented windows (their first 256) after the refit, in the marks' order
        res["rs_augmented_per_mark"] = [float(rs.predict(a.windows[:256]).mean()) for a in aug]
        res["rs_augmented_mean"] = float(np.mean(res["rs_augmented_per_mark"]))
        unmarked = np.flatnonzero(buf.counts == 0)[:2048]  # indices: no copy of B's unmarked rows
        if len(unmarked):
            res["rs_unmarked_mean"] = float(rs.predict(buf.windows[unmarked]).mean())
        rs.save(out / "rs.pt")
        _write_json(out / "rs.json", reward_model_manifest(task, c.l, lmbda=c.lmbda, scaled=rs.scaled, rs_fit=c.rs_fit))
    t_fit = time.perf_counter()
    res.update({"augment_seconds": t_aug - t0, "buffer_seconds": t_buf - t_aug, "fit_seconds": t_fit - t_buf,
                "seconds": t_fit - t0})
    buf.save(out / "buffer.npz")
    _write_json(out / "result.json", res)
    run_tensorboard.log_feedback(wd, i, res)
    if c.prune and i >= 3:  # the next feedback reads buffer i; B⁽⁰⁾ is kept
        (_fb(wd, i - 2) / "buffer.npz").unlink(missing_ok=True)
    return res


def _augment(c: RunConfig, codec: WindowCodec, i: int, marks: Sequence[Mark]) -> list[Any]:
    """Iteration i's marks, each augmented p times with the iteration's own generator."""
    return augment_marks(marks, codec, c.p, np.random.default_rng(_seed(c, i, 6)), c.noise_std, c.rule_scope)


def rebuild_feedback_buffer(cfg: RunConfig, upto: int) -> FeedbackBuffer:
    """B after the feedback of iteration ``upto`` of a headless run, replayed from B⁽⁰⁾: each iteration's
    marks again from its cached summary and the run's simulated user (as :func:`run_iters` made them),
    augmented with the iteration's generator and added by Algorithm 1, as :func:`apply_feedback` did.

    For a run directory whose later feedback buffers were left out of its archive (``iters run-archive
    pack --without-buffer``): they are a function of B⁽⁰⁾ and the marks. Raises RuntimeError where the
    replay cannot be checked against the run's own records (a summary missing, a mark or buffer count that
    differs from the iteration's feedback result)."""
    c, task, codec, wd = _cfg(cfg)
    user = task.user(c.simulated_user)
    buf = FeedbackBuffer.load(_fb(wd, 0) / "buffer.npz", codec)
    for i in range(1, upto + 1):
        result, summary = _fb(wd, i) / "result.json", RunDir(wd).summary(i)
        if not result.exists() or not summary.exists():
            raise RuntimeError(f"iteration {i} of {wd} has no {'feedback result' if not result.exists() else 'summary'}: "
                               "its marks cannot be replayed")
        res = json.loads(result.read_text())
        trajs = pickle.loads(summary.read_bytes())
        marks = marks_on(trajs, user(trajs, c.l))
        if len(marks) != int(res.get("marks", 0)):
            raise RuntimeError(f"iteration {i}: the simulated user marks {len(marks)} windows now, the run "
                               f"recorded {res.get('marks')}: this run was not marked by {c.simulated_user!r}")
        aug = _augment(c, codec, i, marks)
        if aug:
            buf.add_iteration(aug)
        if len(buf) != int(res["buffer_size"]):
            raise RuntimeError(f"iteration {i}: the replayed buffer has {len(buf)} windows, the run recorded "
                               f"{res['buffer_size']}")
    return buf


# --------------------------------------------------------------------------- headless loop
def iteration_row(i: int, ev: dict[str, Any], fb: dict[str, Any], chunk: dict[str, Any], total_marks: int) -> dict:
    row = {"iteration": i, **{k: v for k, v in ev.items() if k != "iteration"}, "feedback": fb.get("marks", 0),
           "total_marks": total_marks, "buffer_size": fb.get("buffer_size"), "rs_train_loss": fb.get("train_loss"),
           "rs_val_loss": fb.get("val_loss"), "rs_marked_mean": fb.get("rs_marked_mean"),
           "train_seconds": chunk.get("train_seconds"), "feedback_seconds": fb.get("seconds")}
    return row


def run_iters(cfg: RunConfig, user: Callable[[Sequence[Trajectory], int], list[MarkSpec]] | None = None,
              progress: bool = True, on_iteration: Callable[[dict], Any] | None = None) -> list[dict[str, Any]]:
    """Run (or resume) all n iterations with a simulated user; returns one metrics row per iteration.

    Holds an exclusive lock on the run directory while it runs: a second process started on the same
    directory (the same ``iters reproduce`` command twice) fails at once instead of interleaving writes.
    """
    c, task, codec, wd = _cfg(cfg)
    user = user or task.user(c.simulated_user)
    with run_dir_lock(wd):
        return _run_iters(cfg, user, progress, on_iteration)


@contextlib.contextmanager
def run_dir_lock(wd: Path) -> Iterator[None]:
    """Exclusive, non-blocking lock on the run directory (``atomic.dir_lock``)."""
    with dir_lock(wd, "run directory"):
        yield


def _run_iters(cfg: RunConfig, user: Callable[[Sequence[Trajectory], int], list[MarkSpec]], progress: bool,
               on_iteration: Callable[[dict], Any] | None) -> list[dict[str, Any]]:
    from tqdm.auto import tqdm

    c, task, codec, wd = _cfg(cfg)
    init_run(cfg)
    rows: list[dict[str, Any]] = []
    total = 0
    outer = tqdm(range(1, c.n + 1), desc=f"ITERS {c.env} λ={c.lmbda} seed={c.seed}", disable=not progress,
                 unit="it")
    for i in outer:
        bar = tqdm(total=c.k, desc=f"chunk {i}", leave=False, disable=not progress, unit="step")

        def cb(done: int, tot: int, bar: Any = bar) -> None:
            bar.n = done
            bar.refresh()
        chunk = train_chunk(cfg, i, cb)
        bar.close()
        trajs = summarize(cfg, i)
        ev = evaluate(cfg, i)
        fb_path = _fb(wd, i) / "result.json"
        if fb_path.exists():
            fb = json.loads(fb_path.read_text())
        else:
            fb = apply_feedback(cfg, i, marks_on(trajs, user(trajs, c.l)))
        total += int(fb.get("marks", 0))
        row = iteration_row(i, ev, fb, chunk, total)
        rows.append(row)
        outer.set_postfix(true=f"{ev.get('true_return', float('nan')):.2f}",
                          env=f"{ev.get('env_return', float('nan')):.2f}", marks=total)
        _write_json(wd / "metrics.json", rows)
        if on_iteration:
            on_iteration(row)
    return rows
