"""Orchestration of one run's phases: iters.core.loop steps + the store, testable without Celery.

Each phase function claims (run, iteration, phase) in the DB, does its work with a heartbeat thread
running, writes its results under the claim, releases it, and returns the follow-up tasks (the Celery
adapter enqueues them *after* the DB commit; a follow-up lost in between is found by :func:`recover`).
A redelivered or duplicated task finds the claim busy or the phase done and returns nothing.
A mark the core cannot use (:class:`~iters.core.augment.MarkRejected`) is the person's input, not a
fault: it is rejected with its reason and the iteration goes back to awaiting feedback. Errors shown
to users (``run.error``, ``iteration.last_error``) carry no traceback, path or worker id; the log does.
Torch is only imported through ``ctx.steps`` (lazily), never at module import.
"""
from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil
import socket
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Protocol, Sequence

from sqlalchemy.orm import Session, sessionmaker

from iters.core.augment import MarkRejected
from iters.core.marks import marks_on
from iters.core.process_stats import process_stats
from iters.core.spec import MarkSpec, Trajectory
from iters.core.trajectory_record import trajectory_from_record
from iters.store import baselines as baselines_repo
from iters.store import iterations as its
from iters.store import runs as runs_repo
from iters.store.models import RUN_TERMINAL, Run
from iters_worker import run_input, store_ops as ops
from iters.settings import Settings
from iters_worker.config import WorkerSettings, run_dir
from iters_worker.feedback_effect import MarkedRange, iteration_effect, mark_effects

log = logging.getLogger("iters_worker")

NextTask = tuple[str, dict[str, Any]]  # (task short name, kwargs)
PhaseFn = Callable[[str, int, int], Any]  # progress(phase, done, total), phases of iters.core.activity


class RunStopped(Exception):
    """The run was stopped (or failed) while we worked: end at this safe point."""


class Steps(Protocol):
    """What the pipeline needs from the core (``iters.core.loop``); tests pass a fake."""

    def make_config(self, run: Run, workdir: Path) -> Any: ...
    def init_run(self, cfg: Any, progress: PhaseFn | None = None) -> Any: ...
    def baselines(self, cfg: Any, cache_dir: Path, progress: PhaseFn | None = None) -> dict[str, dict]: ...
    def train_chunk(self, cfg: Any, i: int, progress_cb: Callable[..., Any]) -> Any: ...
    def summarize(self, cfg: Any, i: int, progress: PhaseFn | None = None) -> list[Trajectory]: ...
    def evaluate(self, cfg: Any, i: int, progress: PhaseFn | None = None) -> dict[str, Any]: ...
    def apply_feedback(self, cfg: Any, i: int, marks: list[Any], progress: PhaseFn | None = None) -> dict[str, Any]: ...
    def task(self, env: str) -> Any: ...


@dataclass
class Context:
    """What a phase needs: the store, the settings, this worker's id and the core steps."""

    session_factory: sessionmaker[Session]
    settings: WorkerSettings
    worker: str
    steps: Steps


@contextmanager
def _session(ctx: Context) -> Iterator[Session]:
    s = ctx.session_factory()
    try:
        yield s
    finally:
        s.close()


class _Heartbeat:
    """Refreshes the claim every ``heartbeat_s`` in a thread; ``lost`` is set if the claim is gone."""

    def __init__(self, ctx: Context, claim: ops.Claim) -> None:
        self.ctx, self.claim = ctx, claim
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="iters-heartbeat")

    def _loop(self) -> None:
        while not self._stop.wait(self.ctx.settings.heartbeat_s):
            try:
                with _session(self.ctx) as s:
                    if not ops.heartbeat(s, self.claim):
                        self.lost.set()
                        return
            except Exception:  # a DB hiccup: try again next beat
                log.exception("heartbeat failed")

    def __enter__(self) -> "_Heartbeat":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


class _Activity:
    """``report(phase, done, total)`` for the core's steps: written as the iteration's activity at once
    when the phase changes or ends, else at most every ``progress_interval_s``; each write is a safe
    point (a stopped run or a lost claim ends the phase there)."""

    def __init__(self, ctx: Context, claim: ops.Claim, hb: "_Heartbeat") -> None:
        self.ctx, self.claim, self.hb = ctx, claim, hb
        self.phase: str | None = None
        self.last = -1e9

    def __call__(self, phase: str, done: int, total: int) -> bool:
        now = time.monotonic()
        if phase == self.phase and done < total and now - self.last < self.ctx.settings.progress_interval_s:
            return True
        self.phase, self.last = phase, now
        _check_active(self.ctx, self.claim, self.hb)
        with _session(self.ctx) as s:
            ops.set_activity(s, self.claim, phase, done, total)
        return True


class PhaseError(RuntimeError):
    """A phase failed; ``final`` when its attempts are used up (iteration and run are failed)."""

    def __init__(self, message: str, final: bool) -> None:
        super().__init__(message)
        self.final = final


def _run(ctx: Context, run_id: int) -> Run:
    with _session(ctx) as s:
        run = s.get(Run, run_id)
        if run is None:
            raise RunStopped(f"run {run_id} does not exist")
        s.expunge(run)
        return run


def _run_exists(ctx: Context, run_id: int) -> bool:
    try:
        with _session(ctx) as s:
            return s.get(Run, run_id) is not None
    except Exception:  # the store is unreachable: treat the error as a real one
        log.exception("could not check whether run %s exists", run_id)
        return True


def _check_active(ctx: Context, claim: ops.Claim, hb: _Heartbeat | None = None) -> None:
    """The safe-point check: raise if our claim was taken over or the run was stopped."""
    if hb is not None and hb.lost.is_set():
        raise ops.ClaimLost(f"claim on run {claim.run_id} iteration {claim.index} lost")
    with _session(ctx) as s:
        run = s.get(Run, claim.run_id)
        if run is None or run.status in RUN_TERMINAL:
            raise RunStopped(f"run {claim.run_id} is {run.status if run else 'deleted'}")


def _claim(ctx: Context, run_id: int, i: int, phase: str) -> ops.Claim | None:
    with _session(ctx) as s:
        c = ops.claim(s, run_id, i, phase, ctx.worker, stale_after_s=ctx.settings.stale_after_s,
                      max_attempts=ctx.settings.max_attempts)
    if isinstance(c, ops.ClaimRefused):
        log.info("run %s iteration %s %s: not claimed (%s: %s)", run_id, i, phase, c.reason, c.detail)
        return None
    log.info("run %s iteration %s %s: claimed by %s (attempt %s)", run_id, i, phase, ctx.worker, c.attempt)
    return c


@contextmanager
def _phase(ctx: Context, claim: ops.Claim) -> Iterator[_Heartbeat]:
    """Heartbeat while the body runs. On a stop: release. On an error: record it and release (the
    task retries) or, on the last attempt, fail the iteration and the run."""
    with _Heartbeat(ctx, claim) as hb:
        try:
            yield hb
        except ops.ClaimLost:
            raise
        except RunStopped as exc:
            with _session(ctx) as s:
                ops.release_with_error(s, claim, f"stopped: {exc}")
            raise
        except Exception as exc:
            if not _run_exists(ctx, claim.run_id):  # deleted meanwhile: its rows are gone, nothing to record
                raise RunStopped(f"run {claim.run_id} was deleted") from exc
            final = claim.attempt >= ctx.settings.max_attempts
            log.exception("run %s iteration %s %s attempt %s of %s on %s failed", claim.run_id, claim.index,
                          claim.phase, claim.attempt, ctx.settings.max_attempts, ctx.worker)
            msg = (f"iteration {claim.index}: {claim.phase} attempt {claim.attempt} of "
                   f"{ctx.settings.max_attempts} failed: {public_error(exc, ctx.worker)}")
            if final:
                msg += f"; once the cause is fixed, resume the run (POST /runs/{claim.run_id}/resume)"
            with _session(ctx) as s:
                (ops.fail if final else ops.release_with_error)(s, claim, msg)
            raise PhaseError(msg, final) from exc


_URL = re.compile(r"\b[a-z][a-z0-9+.-]*://\S+", re.I)
_IP = re.compile(r"\b\d{1,3}(?:\.\d{1,3}){3}(?::\d+)?\b")
_PATH = re.compile(r"(?<![\w.])(?:~|\.{1,2})?(?:/[^\s/:'\"(),;\[\]<>]+){2,}/?")


def public_error(exc: BaseException, worker: str = "", limit: int = 300) -> str:
    """``Type: message`` fit to show a user: the message's first line without URLs, IP addresses, the
    worker's id or host name, and with paths cut to their last part; at most ``limit`` characters."""
    lines = str(exc).strip().splitlines()
    text = lines[0].strip() if lines else ""
    if worker:
        text = text.replace(worker, "<worker>")
    host = socket.gethostname()
    if host:
        text = re.sub(rf"(?<![\w.-]){re.escape(host)}(?::\d+)?(?![\w-])", "<host>", text)
    text = _URL.sub("<url>", text)
    text = _IP.sub("<host>", text)
    text = _PATH.sub(lambda m: "…/" + m.group(0).rstrip("/").rsplit("/", 1)[-1], text)
    out = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return out if len(out) <= limit else out[:limit - 1] + "…"


def config_hash(run: Run) -> str:
    """Key of the baseline cache: env, env kwargs, k, n, DQN parameters."""
    key = {"env": run.env, "env_kwargs": run.env_kwargs, "k": run.k, "n": run.n, "dqn": run.dqn}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()


# ---- phases --------------------------------------------------------------------------------
def start_run(ctx: Context, run_id: int) -> list[NextTask]:
    """B⁽⁰⁾ and (when the run asks for evaluation) the cached M_env / M_true baselines."""
    claim = _claim(ctx, run_id, 1, "init")
    if claim is None:
        return []
    run = _run(ctx, run_id)
    problem = run_input.env_problem(ctx.steps.task(run.env), run)
    if problem is not None:
        with _session(ctx) as s:
            run_input.stop_unstartable(s, run_id, 1, ctx.worker, problem)
        return []
    with _phase(ctx, claim) as hb:
        with _session(ctx) as s:
            runs_repo.set_run_status(s, run_id, "running")
        cfg = ctx.steps.make_config(run, run_dir(ctx.settings, run_id))
        report = _Activity(ctx, claim, hb)
        t0 = time.perf_counter()
        ctx.steps.init_run(cfg, report)
        timings: dict[str, float] = {"buffer0_s": time.perf_counter() - t0}
        metrics: dict[str, Any] = {}
        if run.evaluate_baselines:
            t0 = time.perf_counter()
            chash = config_hash(run)
            with _session(ctx) as s:
                cached = {k: b.metrics for k in ("m_env", "m_true")
                          if (b := baselines_repo.get_baseline(s, run.env, chash, run.seed, k)) is not None}
            if len(cached) < 2:
                computed = ctx.steps.baselines(cfg, Path(ctx.settings.artifacts_dir), report)
                with _session(ctx) as s:
                    for kind, m in computed.items():
                        if kind not in cached:
                            baselines_repo.save_baseline(s, run.env, chash, run.seed, kind, m)
                cached = {**computed, **cached}
            metrics["baselines"] = cached
            timings["baselines_s"] = time.perf_counter() - t0
        with _session(ctx) as s:
            ops.record(s, claim, metrics=metrics, timings=timings, phase_done=True, release=True)
    return [("train_iteration", {"run_id": run_id, "iteration": 1})]


def train_iteration(ctx: Context, run_id: int, i: int) -> list[NextTask]:
    """Train chunk i (from checkpoint i-1), unroll the top-m summary, evaluate, store; then wait for
    feedback, or with ``run.auto`` let the built-in simulated user answer and submit."""
    claim = _claim(ctx, run_id, i, "train")
    if claim is None:
        return []
    run = _run(ctx, run_id)
    st = ctx.settings
    with _phase(ctx, claim) as hb:
        with _session(ctx) as s:
            its.set_iteration_status(s, run_id, i, "training")
        cfg = ctx.steps.make_config(run, run_dir(st, run_id))
        last = {"t": -1e9}
        store_s = [0.0]

        def progress(done: int, total: int | None = None, *_: Any) -> bool:
            now = time.monotonic()
            final = total is not None and done >= total
            if not final and now - last["t"] < st.progress_interval_s:
                return True
            last["t"] = now
            t0 = time.perf_counter()
            _check_active(ctx, claim, hb)
            with _session(ctx) as s:
                if not ops.set_progress(s, claim, int(done), int(total or run.k)):
                    raise ops.ClaimLost("claim lost during training")
                ops.set_activity(s, claim, "training", int(done), int(total or run.k))
            store_s[0] += time.perf_counter() - t0
            return True

        with process_stats() as ru:
            t0, c0 = time.perf_counter(), time.process_time()
            ctx.steps.train_chunk(cfg, i, progress)
            t_train, c_train = time.perf_counter() - t0, time.process_time() - c0
        _check_active(ctx, claim, hb)
        report = _Activity(ctx, claim, hb)
        t0 = time.perf_counter()
        trajs = ctx.steps.summarize(cfg, i, report)
        t_unroll = time.perf_counter() - t0
        t0 = time.perf_counter()
        metrics = ctx.steps.evaluate(cfg, i, report)
        t_eval = time.perf_counter() - t0
        task = ctx.steps.task(run.env)
        t0 = time.perf_counter()
        in_force = _shaping_in_force(ctx, cfg, i, trajs)
        t_in_force = time.perf_counter() - t0
        t0 = time.perf_counter()
        with _session(ctx) as s:
            ops.ensure_held(s, claim)  # a worker that lost its claim must not replace the summary
            its.save_summary(s, run_id, i, trajs, task.feature_names, task.actions,
                             metrics=[task.metrics(t) for t in trajs], commit=False)
            for rank, pen in enumerate(in_force or []):
                its.set_trajectory_shaping(s, run_id, i, rank, pen, field="shaping_before", commit=False)
            s.commit()
        timings = {"train_s": t_train - store_s[0], "train_cpu_s": c_train, "progress_writes_s": store_s[0],
                   **{f"train_{k}": v for k, v in ru.items()},
                   "unroll_s": t_unroll, "evaluate_s": t_eval, "shaping_in_force_s": t_in_force,
                   "store_summary_s": time.perf_counter() - t0}
        auto_marks: list[MarkSpec] | None = None
        if run.auto:
            t0 = time.perf_counter()
            auto_marks = task.user(run.simulated_user)(trajs, run.l)
            timings["simulated_user_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        with _session(ctx) as s:
            if auto_marks is not None:
                ops.add_auto_marks(s, claim, auto_marks)
            timings["store_status_s"] = time.perf_counter() - t0
            ops.record(s, claim, metrics=metrics, timings=timings, status="awaiting_feedback",
                       phase_done=True, release=True)
            if auto_marks is not None:
                its.begin_feedback(s, run_id, i)  # as if the user had submitted
    if run.auto:
        return [("apply_feedback", {"run_id": run_id, "iteration": i})]
    return []


def apply_feedback(ctx: Context, run_id: int, i: int) -> list[NextTask]:
    """Apply iteration i's stored marks (augment, B/M, retrain R_s), then go on or finish the run."""
    claim = _claim(ctx, run_id, i, "feedback")
    if claim is None:
        return []
    run = _run(ctx, run_id)
    with _phase(ctx, claim) as hb:
        t0 = time.perf_counter()
        task = ctx.steps.task(run.env)
        with _session(ctx) as s:
            it = its.get_iteration(s, run_id, i)
            assert it is not None
            rows = its.trajectories_of(s, it.id)
            usable = its.usable_marks(s, run_id, i)  # a mark rejected before is not learned from
            mark_ids = [m.id for m in usable]
            specs = [its.mark_spec(m) for m in usable]
            authors = sorted({m.author_id for m in usable if m.author_id is not None})
            trajs = [row_to_trajectory(r, task.feature_names) for r in rows]
        t_read = time.perf_counter() - t0
        cfg = ctx.steps.make_config(run, run_dir(ctx.settings, run_id))
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            stats = ctx.steps.apply_feedback(cfg, i, marks_on(trajs, specs), _Activity(ctx, claim, hb)) or {}
        except MarkRejected as exc:
            return _hand_back(ctx, claim, run, mark_ids, [exc, *exc.others])
        t_fb, c_fb = time.perf_counter() - t0, time.process_time() - c0
        t0 = time.perf_counter()
        shaping_fn = getattr(ctx.steps, "shaping", None)
        penalties = shaping_fn(cfg, i, trajs) if shaping_fn is not None else None
        before = _shaping_in_force(ctx, cfg, i, trajs)
        ranges = [MarkedRange(mid, sp.trajectory, sp.start_step, sp.end_step) for mid, sp in zip(mark_ids, specs)]
        effect = {"mark_effects": mark_effects(ranges, before, penalties),
                  "effect": iteration_effect([t.env_rewards for t in trajs], ranges, before, penalties)}
        t_shaping = time.perf_counter() - t0
        _check_active(ctx, claim, hb)
        finished = i >= run.n
        t0 = time.perf_counter()
        with _session(ctx) as s:
            for rank, pen in enumerate(penalties or []):
                its.set_trajectory_shaping(s, run_id, i, rank, pen, commit=False)
            its.set_mark_status(s, mark_ids, "applied", commit=False)
            ops.record(s, claim, status="done",
                       metrics={"feedback": {**_jsonable(stats), **_jsonable(effect), "marks": len(specs),
                                              "author_ids": authors}},
                       timings={"feedback_s": t_fb, "feedback_cpu_s": c_fb, "shaping_preview_s": t_shaping, "store_read_s": t_read},
                       phase_done=True)
            if finished:
                runs_repo.set_run_status(s, run_id, "done")
            else:
                its.ensure_iteration(s, run_id, i + 1)
            ops.record(s, claim, timings={"store_write_s": time.perf_counter() - t0}, release=True)
    return [] if finished else [("train_iteration", {"run_id": run_id, "iteration": i + 1})]


def _hand_back(ctx: Context, claim: ops.Claim, run: Run, mark_ids: list[int],
               rejected: list[MarkRejected]) -> list[NextTask]:
    """Marks the core could not use: rejected with their reasons, the iteration awaits feedback again
    (an auto run's simulated user resubmits at once, without them)."""
    reasons = {mark_ids[r.index]: r.reason for r in rejected
               if r.index is not None and 0 <= r.index < len(mark_ids)}
    if not reasons:  # not attributable to one of the marks given: a fault after all
        raise RuntimeError(f"the core rejected a mark it was not given: {rejected[0]}")
    log.warning("run %s iteration %s: marks %s rejected: %s", claim.run_id, claim.index, sorted(reasons),
                reasons)
    with _session(ctx) as s:
        ops.hand_back(s, claim, reasons)
        if run.auto:
            its.begin_feedback(s, claim.run_id, claim.index)
    return [("apply_feedback", {"run_id": claim.run_id, "iteration": claim.index})] if run.auto else []


def recover(ctx: Context, send: Callable[[list[NextTask]], list[NextTask]] | None = None) -> list[NextTask]:
    """Follow-up tasks for abandoned work (dead workers, lost messages); duplicates are no-ops.

    With ``send`` (sends tasks, returns those it could not send), each task is noted as re-enqueued
    only once sent, so a broker outage does not hold the next sweep back; without it, all are noted.
    """
    with _session(ctx) as s:
        found = ops.abandoned_work(s, ctx.settings.stale_after_s, ctx.settings.requeue_after_s)
    out: list[NextTask] = []
    for name, run_id, i in found:
        kw: dict[str, Any] = {"run_id": run_id}
        if name != "start_run":
            kw["iteration"] = i
        out.append((name, kw))
    if not out:
        return out
    log.warning("recovery: re-enqueueing %s", out)
    unsent = send(out) if send is not None else []
    with _session(ctx) as s:
        for name, kw in out:
            if (name, kw) not in unsent:
                ops.mark_requeued(s, name, kw["run_id"])
    return [t for t in out if t not in unsent]


def remove_run_files(settings: Settings, run_id: int, session_factory: sessionmaker[Session] | None = None) -> bool:
    """Remove a deleted run's artifact directory (``artifacts_dir/run_<id>``); False if there was none.

    Only that directory, computed from the integer id, is touched: a symlink in its place is
    unlinked, not followed. With ``session_factory``, a run that still exists keeps its files
    (a stray message must not wipe a live run's checkpoints).
    """
    if isinstance(run_id, bool) or not isinstance(run_id, int) or run_id < 1:
        raise ValueError(f"not a run id: {run_id!r}")
    if session_factory is not None:
        with session_factory() as s:
            if s.get(Run, run_id) is not None:
                log.warning("run %s still exists: its files are kept", run_id)
                return False
    base = Path(settings.artifacts_dir).resolve()
    target = run_dir(settings, run_id)
    if target.parent.resolve() != base or target.name != f"run_{run_id}":
        raise ValueError(f"{target} is not a run directory under {base}")
    if target.is_symlink() or target.is_file():
        target.unlink()
        return True
    if not target.exists():
        return False
    shutil.rmtree(target)
    log.info("run %s: removed %s", run_id, target)
    return True


# ---- helpers -------------------------------------------------------------------------------
def _shaping_in_force(ctx: Context, cfg: Any, i: int, trajs: Sequence[Trajectory]) -> list[list[float]] | None:
    """λ·R_s per step under the R_s iteration i trained with, when the steps can tell (None: no R_s yet)."""
    fn = getattr(ctx.steps, "shaping_in_force", None)
    return fn(cfg, i, trajs) if fn is not None else None


def row_to_trajectory(row: Any, feature_names: Sequence[str]) -> Trajectory:
    """A stored TrajectoryRow back to spec.Trajectory (what the user saw is what is learned from)."""
    return trajectory_from_record({"id": row.id, "rank": row.rank, "steps": row.steps, "final": row.final},
                                  feature_names)


def _jsonable(d: Any) -> Any:
    if isinstance(d, dict):
        return {str(k): _jsonable(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    if hasattr(d, "item"):
        return d.item()
    if is_dataclass(d):
        return {f.name: _jsonable(getattr(d, f.name)) for f in fields(d)}
    if isinstance(d, (int, float, str, bool)) or d is None:
        return d
    return str(d)
