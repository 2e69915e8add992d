"""Env processes per chunk: the product's chunk with n_envs = 1 vs 2, side by side, and what limits it.

Each arm is ``loop.train_chunk(cfg, 2)`` at the task's defaults (its DQN settings, λ, l; the ITERS stack:
ShapedReward with an R_s in every env, ShapingReplayBuffer, relabel, checkpoint load and save, env
processes started and closed), after a chunk 1 of 500 transitions trained once per arm (untimed). Each
repeat deletes checkpoint 2 and trains that chunk again from checkpoint 1, as a next or resumed chunk does.
The arms alternate (1, 2 then 2, 1 ...) and the ratio is taken per repeat. GridWorld is the contrast: an
env whose step is cheaper than the pipe round trip.

With 2 envs the chunk runs its gradient steps while the env processes step (``OverlapDQN``,
core/vec_overlap.py); ``--plain-arm`` adds a third arm, 2 envs in plain SB3's order (gradient steps after
the env step, ``OverlapDQN.overlap_env_steps = False``), interleaved with the other two, and reports 2 envs
with / without the overlap per repeat.

Breakdown, measured inside the timed chunks (the chunk's VecEnv is wrapped in a clock, and ``DQN.train``
is clocked: the same transitions, a few µs per step): the main process's wait for the env step (incl. IPC
and lock-step with 2; minus the gradient steps it runs meanwhile), its gradient steps (of which those run
during the env step: ``gradient_overlapped_s``), starting and stopping the env processes, and the rest (SB3's
per-step Python: action selection, buffer writes; checkpoint load, relabel, save); plus main-process CPU
(``process_time``). Separately, with random actions and interleaved: the env stack stepped in this process,
in one env process (minus in-process = IPC: pickling, pipes, waking processes) and in two (minus one =
lock-step: waiting for the slower env and sharing the cores). How it would grow with more cores is a model
from CPU times, which a busy machine does not change: n processes on n free cores cost per transition the
slowest of n env steps (resampled from the 1-env chunk's steps) / n + the main process's CPU per
transition with 2 envs.

    python bench/vec_env_chunk.py --budget reduced          # k = 2,000, 3 repeats, Highway + GridWorld
    python bench/vec_env_chunk.py --k 1500 --repeats 3 --envs highway
    python bench/vec_env_chunk.py --k 1500 --repeats 4 --envs highway --plain-arm   # overlap on / off too
    python bench/vec_env_chunk.py --k 1200 --repeats 3 --envs highway --more-envs 4  # and 4 env processes

``--more-envs N ...`` adds arms of N env processes (interleaved with the others), e.g. more processes than
the machine has cores: while one env process of a vec-step is still stepping, the others' cores are free,
and with more processes than cores that time goes to another env's step instead of waiting.
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from stable_baselines3 import DQN
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from iters.core import loop, training
from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.reward_model import RewardModel, configure_torch_threads
from iters.core.vec_overlap import OverlapDQN

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report  # noqa: E402

NAME = "vec_env_chunk"
ARMS = (1, 2)
PLAIN = "2p"  # the --plain-arm: 2 envs, gradient steps after the env step (plain SB3's order)


def _arm_envs(arm: int | str) -> int:
    return 2 if arm == PLAIN else int(arm)


@contextlib.contextmanager
def _overlap(arm: int | str) -> Iterator[None]:
    """The arm's order of gradient steps and env steps (the product's: overlapped with 2 envs)."""
    before = OverlapDQN.overlap_env_steps
    OverlapDQN.overlap_env_steps = arm != PLAIN
    try:
        yield
    finally:
        OverlapDQN.overlap_env_steps = before


class _Clock:
    """Seconds the main process spent waiting for env steps, in gradient steps, starting/stopping envs."""

    def __init__(self) -> None:
        self.env = self.grad = self.procs = 0.0
        self.grad_in_step = 0.0  # gradient steps run between step_async and step_wait (the overlap)
        self.in_step = False
        self.vec_steps = 0
        self.step_cpu: list[float] = []  # main-process CPU per vec-step (1 env: the env step itself)


CLOCK = _Clock()


class _TimedVec(VecEnvWrapper):
    """Clocks step_async → step_wait (for 1 env: DummyVecEnv, exactly what SB3 wraps a gym env in)."""

    def reset(self) -> Any:
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        self._t, self._c = time.perf_counter(), time.process_time()
        CLOCK.in_step = True
        self.venv.step_async(actions)

    def step_wait(self) -> Any:
        out = self.venv.step_wait()
        CLOCK.in_step = False
        CLOCK.env += time.perf_counter() - self._t
        CLOCK.step_cpu.append(time.process_time() - self._c)
        CLOCK.vec_steps += 1
        return out

    def close(self) -> None:
        t = time.perf_counter()
        self.venv.close()
        CLOCK.procs += time.perf_counter() - t


@contextlib.contextmanager
def _clocked() -> Iterator[None]:
    make, train = training.make_train_env, DQN.train

    def timed_make(*a: Any, **kw: Any) -> VecEnv:
        t = time.perf_counter()
        env = make(*a, **kw)
        CLOCK.procs += time.perf_counter() - t
        return _TimedVec(env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env]))

    def timed_train(self: DQN, *a: Any, **kw: Any) -> None:
        t = time.perf_counter()
        train(self, *a, **kw)
        dt = time.perf_counter() - t
        CLOCK.grad += dt
        if CLOCK.in_step:
            CLOCK.grad_in_step += dt

    training.make_train_env, DQN.train = timed_make, timed_train  # type: ignore[method-assign]
    try:
        yield
    finally:
        training.make_train_env, DQN.train = make, train  # type: ignore[method-assign]


def _cfg(env: str, wd: Path, k: int, n_envs: int) -> loop.RunConfig:
    return loop.RunConfig(env=env, workdir=str(wd), k=k, n=2, seed=0, n_envs=n_envs)


SETUP_K = 500  # chunk 1: past learning_starts (200), a replay buffer to load and relabel; shorter than k to save time


def _setup(env: str, wd: Path, k: int, arm: int | str) -> loop.RunConfig:
    """Chunk 1 (unshaped, as in a run; SETUP_K transitions) and an R_s for chunk 2 (random weights: a fit's
    forward costs the same)."""
    n_envs = _arm_envs(arm)
    cfg = _cfg(env, wd, k, n_envs)
    with _overlap(arm):
        loop.train_chunk(_cfg(env, wd, min(k, SETUP_K), n_envs), 1)
    c = cfg.resolved()
    RewardModel(WindowCodec(get_task(env), c.l).size, seed=0).save(wd / "feedback" / "iter_1" / "rs.pt")
    return cfg


def _timed_chunk(cfg: loop.RunConfig, arm: int | str) -> dict[str, float]:
    shutil.rmtree(Path(cfg.workdir) / "ckpt" / "iter_2", ignore_errors=True)
    load = os.getloadavg()[0]
    global CLOCK
    CLOCK = _Clock()
    with _clocked(), _overlap(arm):
        t, c = time.perf_counter(), time.process_time()
        meta = loop.train_chunk(cfg, 2)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
    steps = int(meta["num_timesteps"]) - int(meta["start_steps"])
    cpu_steps = np.asarray(CLOCK.step_cpu)
    draws = np.random.default_rng(0).choice(cpu_steps, size=(20000, 8))
    # the slowest of n env steps over the mean one: what lock-step costs with n envs on n free cores
    straggler = {n: float(draws[:, :n].max(axis=1).mean() / cpu_steps.mean()) for n in (2, 4, 8)}
    return {"step_cpu_mean_s": float(cpu_steps.mean()), "straggler": straggler, "wall_s": wall, "main_cpu_s": cpu,
            "train_s": float(meta["train_seconds"]), "transitions": steps,
            "steps_per_s": steps / wall, "load1": load, "env_wait_s": CLOCK.env - CLOCK.grad_in_step,
            "gradient_s": CLOCK.grad, "gradient_overlapped_s": CLOCK.grad_in_step,
            "procs_s": CLOCK.procs, "vec_steps": CLOCK.vec_steps,
            "other_s": wall - CLOCK.env - (CLOCK.grad - CLOCK.grad_in_step) - CLOCK.procs}


def _step_loop(env: Any, steps: int, n_actions: int, rng: np.random.Generator) -> float:
    """Seconds per step (gym env) or per vec-step (VecEnv) with random actions."""
    vec = hasattr(env, "num_envs")
    if vec:
        env.reset()
    else:
        env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        if vec:
            env.step(rng.integers(n_actions, size=env.num_envs))
        else:
            _, _, term, trunc, _ = env.step(int(rng.integers(n_actions)))
            if term or trunc:
                env.reset()
    return (time.perf_counter() - t0) / steps


def _stepping(env: str, steps: int, repeats: int) -> dict[str, Any]:
    """Env step in-process, in 1 env process, in 2 env processes (interleaved), and the per-chunk process start."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    task = get_task(env)
    c = _cfg(env, Path("/tmp"), 1, 1).resolved()
    codec = WindowCodec(task, c.l)
    rs = RewardModel(codec.size, seed=0)

    def shaped() -> Any:
        return training.make_shaped_env(task, c.env_kwargs, codec, rs, c.lmbda, 0)

    local = shaped()
    sub1 = SubprocVecEnv([shaped], start_method=training.ENV_START_METHOD)
    sub2 = training.make_train_env(task, c.env_kwargs, codec, rs, c.lmbda, 0, n_envs=2)
    rng = np.random.default_rng(0)
    for e in (local, sub1, sub2):
        _step_loop(e, 5, task.n_actions, rng)  # warm-up
    res: dict[str, list[float]] = {"local": [], "sub1": [], "sub2": []}
    for r in range(repeats):
        order = ("local", "sub1", "sub2") if r % 2 == 0 else ("sub2", "sub1", "local")
        for name in order:
            res[name].append(_step_loop({"local": local, "sub1": sub1, "sub2": sub2}[name], steps, task.n_actions,
                                        rng))
    for e in (local, sub1, sub2):
        e.close()
    start = []
    for _ in range(3):  # what every chunk pays to start and stop its env processes (the forkserver is up)
        t = time.perf_counter()
        e = training.make_train_env(task, c.env_kwargs, codec, rs, c.lmbda, 0, n_envs=2)
        e.reset()
        e.close()
        start.append(time.perf_counter() - t)
    return {k: report.spread(v) for k, v in res.items()} | {"process_start_s": report.spread(start),
                                                             "steps": steps, "raw": res}


def _gradient_step_s(cfg: loop.RunConfig, updates: int) -> dict[str, float]:
    """Seconds per DQN update (the task's batch size) on the replay buffer of the arm's checkpoint 2."""
    from stable_baselines3.common.logger import configure

    c = cfg.resolved()
    task = get_task(c.env)
    env = training.make_shaped_env(task, c.env_kwargs, WindowCodec(task, c.l), None, 0.0, 0)
    model = training.load_checkpoint(Path(c.workdir) / "ckpt" / "iter_2", env)
    model.set_logger(configure(None, []))
    model.train(gradient_steps=10, batch_size=model.batch_size)  # warm-up
    times = []
    for _ in range(3):
        t = time.perf_counter()
        model.train(gradient_steps=updates, batch_size=model.batch_size)
        times.append((time.perf_counter() - t) / updates)
    env.close()
    return report.spread(times)


def bench_env(env: str, k: int, repeats: int, root: Path, burn_s: float, step_count: int,
              arms: tuple[int | str, ...] = ARMS) -> dict[str, Any]:
    cfgs = {}
    for n in arms:
        t = time.perf_counter()
        cfgs[n] = _setup(env, root / f"{env}-e{n}", k, n)
        print(f"{env}: chunk 1 of arm {n} (setup) {time.perf_counter() - t:.1f}s", flush=True)
    runs: dict[int | str, list[dict[str, float]]] = {n: [] for n in arms}
    ratios, burns, overlap = [], [], []
    more = [n for n in arms if n not in ARMS and n != PLAIN]
    more_ratios: dict[int | str, list[float]] = {n: [] for n in more}
    for r in range(repeats):
        for n in (arms if r % 2 == 0 else arms[::-1]):
            runs[n].append(_timed_chunk(cfgs[n], n))
        a, b = runs[1][-1], runs[2][-1]
        ratios.append(b["steps_per_s"] / a["steps_per_s"])
        for n in more:
            more_ratios[n].append(runs[n][-1]["steps_per_s"] / a["steps_per_s"])
        if PLAIN in runs:
            overlap.append(b["steps_per_s"] / runs[PLAIN][-1]["steps_per_s"])
        if burn_s:
            burns.append(report.busy_loop_rate(2, burn_s, "forkserver") / report.busy_loop_rate(1, burn_s, "forkserver"))
        print(f"{env} repeat {r}: n_envs=1 {a['wall_s']:.1f}s ({a['steps_per_s']:.1f}/s), n_envs=2 "
              f"{b['wall_s']:.1f}s ({b['steps_per_s']:.1f}/s), ratio {ratios[-1]:.2f}"
              + (f"; 2 envs plain order {runs[PLAIN][-1]['wall_s']:.1f}s, overlap/plain {overlap[-1]:.2f}"
                 if overlap else "")
              + (f", busy-loop 2/1 {burns[-1]:.2f}" if burns else ""), flush=True)
    stepping = _stepping(env, step_count, repeats)
    grad = _gradient_step_s(cfgs[1], 300 if env == "highway" else 1000)
    return {"k": k, "transitions": {n: runs[n][0]["transitions"] for n in arms}, "runs": runs,
            "ratio": report.spread(ratios), "more_ratios": {str(n): report.spread(v) for n, v in more_ratios.items()},
            "overlap_ratio": report.spread(overlap) if overlap else None,
            "plain_ratio": report.spread([runs[PLAIN][i]["steps_per_s"] / runs[1][i]["steps_per_s"]
                                          for i in range(repeats)]) if overlap else None,
            "burn_ratio": report.spread(burns) if burns else None,
            "ratio_over_burn": report.spread([r / b for r, b in zip(ratios, burns)]) if burns else None,
            "stepping": stepping, "gradient_step_s": grad,
            "n_envs_default": get_task(env).defaults.get("n_envs", 1)}


def default_targets(e: dict[str, Any], repeats: int) -> list[dict[str, Any]]:
    """The chunk at the task's default number of env processes / 1 env, if an arm of ``--more-envs`` ran it."""
    n = e["n_envs_default"]
    got = e.get("more_ratios", {}).get(str(n))
    if got is None:
        return []
    return [{"item": f"Highway chunk at the default n_envs ({n} env processes on this machine) / 1 (steps/s)",
             "target": "≥ 1.6", "measured": got, "met": bool(got["median"] >= 1.6),
             "note": f"what a run gets by default; k = {e['k']}, {repeats} repeats interleaved with the 1- and "
                     "2-process arms"}]


def _breakdown(e: dict[str, Any]) -> dict[str, Any]:
    """Per-transition seconds of each part (medians over repeats), and the free-core model."""
    def per(n: int, key: str) -> float:
        return float(np.median([r[key] / r["transitions"] for r in e["runs"][n]]))

    parts = {n: {key: per(n, key) for key in ("wall_s", "env_wait_s", "gradient_s", "gradient_overlapped_s",
                                              "procs_s", "other_s", "main_cpu_s")} for n in e["runs"]}
    st = e["stepping"]
    local, sub1, sub2 = st["local"]["median"], st["sub1"]["median"], st["sub2"]["median"]
    # free-core model from CPU times (they do not depend on how busy the machine is): with 1 env the chunk
    # is its main process's CPU; with n env processes on n free cores a vec-step costs the slowest of n env
    # steps (resampled from the 1-env chunk's own steps), shared by n transitions, plus the main process's
    # own CPU per transition in the 2-env chunk (gradient steps, action selection, its side of the IPC), plus
    # the pipe round trip per vec-step as measured in this run (pessimistic on idle cores)
    env_cpu = float(np.median([r["step_cpu_mean_s"] for r in e["runs"][1]]))
    straggler = {n: float(np.median([r["straggler"][n] for r in e["runs"][1]])) for n in (2, 4, 8)}
    t1, serial, ipc = parts[1]["main_cpu_s"], parts[2]["main_cpu_s"], max(0.0, sub1 - local)
    model = {n: t1 / ((env_cpu * straggler[n] + ipc) / n + serial) for n in (2, 4, 8)}
    return {"parts": parts, "env_step_s": local, "ipc_s": sub1 - local, "lockstep_s": sub2 - sub1,
            "vec_step_2_s": sub2, "env_step_cpu_s": env_cpu, "straggler": straggler, "serial_cpu_s": serial,
            "one_env_cpu_s": t1, "model": model, "limit": t1 / serial}


def main() -> None:
    def more(ap: Any) -> None:
        ap.add_argument("--plain-arm", action="store_true",
                        help="add an arm of 2 envs in plain SB3's order (gradient steps after the env step)")
        ap.add_argument("--more-envs", type=int, nargs="+", default=[],
                        help="add arms of this many env processes (e.g. 4: more than the cores)")
    a, k, repeats = report.chunk_bench_args(__doc__.splitlines()[0], ["highway", "gridworld"], more=more)
    extra = tuple(n for n in dict.fromkeys(a.more_envs) if n not in ARMS)
    arms: tuple[int | str, ...] = (*ARMS, *extra, *((PLAIN,) if a.plain_arm else ()))
    configure_torch_threads(1)
    t_start = time.perf_counter()
    machine = report.machine_info()
    envs: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="vec_env_chunk-") as tmp:
        for env in a.envs:
            steps = {"smoke": 30, "reduced": 200, "full": 500}[a.budget] if env == "highway" else \
                {"smoke": 300, "reduced": 2000, "full": 5000}[a.budget]
            envs[env] = bench_env(env, k, repeats, Path(tmp), 2.0 if env == "highway" else 0.0, steps, arms)
            envs[env]["breakdown"] = _breakdown(envs[env])
    ms = lambda s: s * 1e3  # noqa: E731
    rows, parts, growth, targets, overlap_rows, more_rows = [], [], [], [], [], []
    for env, e in envs.items():
        b = e["breakdown"]
        sps = {n: report.spread([r["steps_per_s"] for r in e["runs"][n]]) for n in ARMS}
        wall = {n: report.spread([r["wall_s"] for r in e["runs"][n]]) for n in ARMS}
        rows.append([env, e["k"], e["transitions"][2], wall[1], wall[2], sps[1], sps[2], e["ratio"], e["burn_ratio"],
                     e["ratio_over_burn"], e["n_envs_default"]])
        for n in arms:
            p = b["parts"][n]
            parts.append([env, "2 (plain order)" if n == PLAIN else n, ms(p["wall_s"]), ms(p["env_wait_s"]),
                          ms(p["gradient_s"]), ms(p["gradient_overlapped_s"]), ms(p["procs_s"]), ms(p["other_s"]),
                          ms(p["main_cpu_s"])])
        for n in extra:
            more_rows.append([env, n, e["transitions"][n], report.spread([r["wall_s"] for r in e["runs"][n]]),
                              report.spread([r["steps_per_s"] for r in e["runs"][n]]), e["more_ratios"][str(n)],
                              e["ratio"]])
        if e.get("overlap_ratio"):
            overlap_rows.append([env, e["k"], wall[2], report.spread([r["wall_s"] for r in e["runs"][PLAIN]]),
                                 e["overlap_ratio"], e["ratio"], e["plain_ratio"]])
        growth.append([env, ms(b["env_step_cpu_s"]), ms(b["serial_cpu_s"]), b["straggler"][2], b["straggler"][4],
                       *[b["model"][n] for n in (2, 4, 8)], b["limit"], ms(b["env_step_s"]), ms(b["ipc_s"]),
                       ms(b["lockstep_s"]), e["stepping"]["process_start_s"], e["gradient_step_s"]])
        if env == "highway":
            targets.append({"item": "Highway chunk, 2 env processes / 1 (steps/s)", "target": "≥ 1.6",
                            "measured": e["ratio"], "met": bool(e["ratio"]["median"] >= 1.6),
                            "note": f"loop.train_chunk at the task's defaults, k = {e['k']} "
                                    f"({e['transitions'][2]} with 2 envs), {repeats} interleaved repeats; busy-loop "
                                    f"control 2/1 {report._cell(e['burn_ratio'])}; free-core model "
                                    f"{b['model'][2]:.2f}×"})
            targets += default_targets(e, repeats)
    notes = [
        "Each arm is the product's chunk (loop.train_chunk, chunk 2 of a run: load checkpoint 1, relabel the buffer "
        "with R_s, train k transitions with R_s in every env, save checkpoint 2), including the start and stop of "
        "its env processes; only chunk 1 (setup) is untimed. k with 2 envs is rounded up to a multiple of 2.",
        "steps/s = transitions / wall s of the whole call; ratio = steps/s(2) / steps/s(1) per repeat (arms "
        "alternate 1,2 / 2,1), then its median [min–max].",
        "busy-loop 2/1: two pure-Python busy loops against one, right after each pair: what the shared machine "
        "gave 2 processes at that moment (2.0 = two free cores); the chunk ratio cannot exceed it by much. "
        "ratio / busy-loop ratio (per repeat) says how much of what the machine offered the chunk used.",
        "In-chunk parts per transition: waiting for the env step = step_async → step_wait of the chunk's VecEnv "
        "(1 env: the DummyVecEnv SB3 would build; 2 envs: incl. IPC and lock-step), minus the gradient steps the "
        "main process runs meanwhile (2 envs: OverlapDQN runs them between step_async and step_wait); gradient = "
        "DQN.train (of which during the env step); rest = wall − env wait − gradient steps: SB3's per-step Python "
        "(action selection, buffer writes) and checkpoint load, relabel, save.",
        "Model for n env processes on n free cores (from CPU times, which do not depend on the machine's load): "
        "s/transition ≈ (env step CPU × (slowest of n steps / mean step) + IPC) / n + main-process CPU per "
        "transition of the 2-env chunk; 1 env = the 1-env chunk's main-process CPU per transition. The "
        "slowest-of-n factor is resampled from the 1-env chunk's own step times (resets make some steps longer); "
        "IPC is this run's (pipe wake-ups cost more on a loaded machine); each env process is assumed to have a "
        "core. The model adds the main process's CPU after the env step (plain SB3's order); the product's chunk "
        "runs its gradient steps during the env step, so with a core for the main process too it is a lower "
        "bound.",
    ]
    hw = envs.get("highway", {}).get("breakdown")
    if hw:
        p1, p2 = hw["parts"][1], hw["parts"][2]
        burn = envs["highway"]["burn_ratio"]
        notes.append(
            f"Highway: with 1 env, {ms(p1['env_wait_s']):.1f} of {ms(p1['wall_s']):.1f} ms per transition is the "
            f"env step; with 2 processes the main process itself needs {ms(hw['serial_cpu_s']):.1f} ms CPU per "
            f"transition (its gradient steps: {ms(p2['gradient_s']):.1f} ms wall) and waits for the rest. On free "
            f"cores the model gives {hw['model'][2]:.2f}× with 2, {hw['model'][4]:.2f}× with 4 and "
            f"{hw['model'][8]:.2f}× with 8 env processes (at most {hw['limit']:.1f}×: the main process's serial "
            f"work, mostly gradient steps, remains; each doubling adds less). Measured here: "
            f"{envs['highway']['ratio']['median']:.2f}× "
            f"while the busy-loop control gave 2 processes {burn['median'] if burn else float('nan'):.2f}× of one.")
    for n in extra:
        if "highway" in envs:
            e = envs["highway"]
            notes.append(f"Highway with {n} env processes on {len(os.sched_getaffinity(0))} cores: "
                         f"{e['more_ratios'][str(n)]['median']:.2f}× the steps/s of 1 env (2 processes: "
                         f"{e['ratio']['median']:.2f}× in the same run). Transitions differ with the number of "
                         "env processes (a run keeps its first chunk's).")
    if "gridworld" in envs:
        gb, ge = envs["gridworld"]["breakdown"], envs["gridworld"]
        notes.append(f"GridWorld (default 1 env): env step {ms(gb['env_step_s']) * 1e3:.0f} µs against a pipe round "
                     f"trip of {ms(gb['ipc_s']) * 1e3:.0f} µs; its 2-process chunk ran at {ge['ratio']['median']:.2f}× "
                     "the 1-env one.")
    res = {
        "title": "Env processes per chunk: the product's chunk with n_envs = 1 vs 2 (side by side)",
        "budget": a.budget, "machine": machine, "seconds": time.perf_counter() - t_start,
        "command": report.bench_command("bench/vec_env_chunk.py"),
        "config": {"k": k, "repeats": repeats, "envs": a.envs, "torch_threads": 1, "arms": list(arms),
                   "start_method": training.ENV_START_METHOD, "cpus": len(os.sched_getaffinity(0))},
        "envs": envs,
        "tables": [
            {"title": "Chunk (loop.train_chunk, chunk 2) with 1 and 2 env processes",
             "columns": ["env", "k", "k with 2 envs", "1 env s", "2 envs s", "1 env steps/s", "2 envs steps/s",
                         "ratio 2/1", "busy-loop 2/1 (machine)", "ratio / busy-loop ratio", "task default n_envs"],
             "rows": rows},
            {"title": "Where a transition's time goes inside the timed chunks (ms per transition, medians)",
             "columns": ["env", "n_envs", "chunk", "waiting for env step", "gradient steps",
                         "of which during the env step", "env processes start/stop", "rest (main process)",
                         "main-process CPU"], "rows": parts},
            {"title": "What limits it, and how it would grow with n env processes on n free cores (model from "
                      "the measured CPU times; then this run's wall-clock IPC and lock-step)",
             "columns": ["env", "env step CPU ms (in chunk, 1 env)", "main-process CPU ms / transition (2 envs)",
                         "slowest of 2 / mean step", "slowest of 4 / mean", "model ×, 2 procs", "model ×, 4",
                         "model ×, 8", "limit × (n → ∞)", "env step ms (random actions)", "IPC ms / step",
                         "lock-step ms / vec-step", "env processes start+stop s", "gradient step s (alone)"],
             "rows": growth},
            *([{"title": "2 envs: gradient steps during the env step (the product) / after it (plain SB3's order)",
                "columns": ["env", "k", "2 envs s", "2 envs plain order s", "steps/s overlap / plain",
                            "ratio 2/1", "ratio 2 plain order / 1"], "rows": overlap_rows}] if overlap_rows else []),
            *([{"title": "More env processes (--more-envs), interleaved with the arms above",
                "columns": ["env", "env processes", "k", "chunk s", "steps/s", "ratio n/1", "ratio 2/1 (same run)"],
                "rows": more_rows}] if more_rows else []),
        ],
        "targets": targets,
        "notes": notes,
    }
    path = report.write_result(NAME, res, a.out)
    for tbl in res["tables"]:
        print(tbl["title"])
        for row in tbl["rows"]:
            print("   ", [report._cell(c) for c in row])
    for n in notes[-2:]:
        print(n)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
