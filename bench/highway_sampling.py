"""Highway-fast-v0 steps/s with 1 and with 2 environments in parallel, and the chunk time.

The env is the task's (``get_task("highway").make_env()``: highway-fast-v0, 4 lanes, Kinematics of 5
vehicles, plus ITERS's R_true/frame wrapper), stepped with uniformly random actions (reset on episode end).

- *processes*: 1 process vs 2 processes stepping at the same time (each its own env, started by a
  barrier); throughput = all steps / wall time. Both in fresh spawned processes, so they pay the same.
- *vec env*: ``DummyVecEnv`` with 1 env vs ``SubprocVecEnv`` with 2 (lock-step, what SB3 would use).
- Repeats are interleaved (single, pair, pair, single, ...) so drift in the machine's load hits both.

Chunk time for k = 10,000: k / (env steps/s) + k × (one DQN gradient step, batch 32, measured on this
env's observation) for 1 env and for 2 envs (same number of gradient steps), checked against a real
``DQN.learn`` of a few hundred steps with 1 env.

    python bench/highway_sampling.py --budget reduced
"""
from __future__ import annotations

import multiprocessing as mp
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report  # noqa: E402

NAME = "highway_sampling"
K_PAPER = 10_000

BUDGETS: dict[str, dict[str, Any]] = {
    "smoke": {"steps": 10, "repeats": 1, "burn_s": 0.5,  "grad_steps": 20, "learn_steps": 0, "vec": False},
    "reduced": {"steps": 100, "repeats": 3, "burn_s": 3,  "grad_steps": 300, "learn_steps": 200, "vec": True},
    "full": {"steps": 500, "repeats": 5, "burn_s": 5,  "grad_steps": 1000, "learn_steps": 1000, "vec": True},
}


def _make_env() -> Any:
    from iters.core.envs.registry import get_task

    return get_task("highway").make_env()


def _step_loop(env: Any, steps: int, rng: np.random.Generator) -> int:
    n_act = env.action_space.n
    episodes = 0
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(n_act)))
        if term or trunc:
            env.reset()
            episodes += 1
    return episodes


def _proc_worker(steps: int, seed: int, barrier: Any, q: Any) -> None:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    env = _make_env()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    _step_loop(env, 5, rng)  # warm-up
    barrier.wait()
    t0, c0 = time.perf_counter(), time.process_time()
    _step_loop(env, steps, rng)
    t1, c1 = time.perf_counter(), time.process_time()
    q.put((steps, t0, t1, (c1 - c0) / (t1 - t0)))
    env.close()


CPU_SHARE: dict[int, list[float]] = {1: [], 2: []}


def _procs(n: int, steps: int, seed: int) -> float:
    """env steps/s of n processes stepping together (wall from the common start to the last finish).

    Also records each process's CPU time / wall time (1.0 = it had a core to itself) in CPU_SHARE[n].
    """
    ctx = mp.get_context("spawn")
    barrier, q = ctx.Barrier(n), ctx.Queue()
    ps = [ctx.Process(target=_proc_worker, args=(steps, seed + i, barrier, q)) for i in range(n)]
    for p in ps:
        p.start()
    res = [q.get(timeout=1800) for _ in ps]
    for p in ps:
        p.join(timeout=60)
    start = min(r[1] for r in res)  # perf_counter is CLOCK_MONOTONIC: comparable across processes
    end = max(r[2] for r in res)
    CPU_SHARE.setdefault(n, []).extend(r[3] for r in res)
    return sum(r[0] for r in res) / (end - start)


def _vec(venv: Any, steps: int, rng: np.random.Generator) -> float:
    n, n_act = venv.num_envs, venv.action_space.n
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.step(rng.integers(n_act, size=n))
    return n * steps / (time.perf_counter() - t0)


def _gradient_step_s(grad_steps: int) -> dict[str, Any]:
    """Seconds per DQN gradient step (batch 32, the task's DQN kwargs) on highway observations."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.logger import configure

    from iters.core.envs.registry import get_task
    from iters.core.reward_model import configure_torch_threads
    from iters.core.training import dqn_kwargs_for

    configure_torch_threads(1)
    task = get_task("highway")
    env = _make_env()
    kw = dqn_kwargs_for(task)
    model = DQN("MlpPolicy", env, seed=0, device="cpu", verbose=0, **kw)
    model.set_logger(configure(None, []))
    obs_space = env.observation_space
    rng = np.random.default_rng(0)
    for _ in range(1000):  # synthetic transitions: the gradient step's cost does not depend on the data
        o = obs_space.sample()[None]
        model.replay_buffer.add(o, obs_space.sample()[None], np.array([[rng.integers(5)]]), np.array([0.1]),
                                np.array([False]), [{}])
    model.train(gradient_steps=10, batch_size=kw["batch_size"])  # warm-up
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        model.train(gradient_steps=grad_steps, batch_size=kw["batch_size"])
        times.append((time.perf_counter() - t0) / grad_steps)
    env.close()
    return report.spread(times)


def _real_learn(steps: int) -> float:
    """Seconds per step of a real DQN.learn on the task env (1 env, learning from the start)."""
    from stable_baselines3 import DQN

    from iters.core.envs.registry import get_task
    from iters.core.reward_model import configure_torch_threads
    from iters.core.training import dqn_kwargs_for

    configure_torch_threads(1)
    env = _make_env()
    kw = {**dqn_kwargs_for(get_task("highway")), "learning_starts": 32}
    model = DQN("MlpPolicy", env, seed=0, device="cpu", verbose=0, **kw)
    model.learn(40)  # warm-up past learning_starts
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    dt = time.perf_counter() - t0
    env.close()
    return dt / steps


def run(budget: str = "reduced", out: str | Path = report.RESULTS_DIR) -> dict[str, Any]:
    cfg = BUDGETS[budget]
    out = Path(out)
    t_start = time.perf_counter()
    machine = report.machine_info()
    one, two, ratios, burn_ratios = [], [], [], []
    for r in range(cfg["repeats"]):
        order = (1, 2) if r % 2 == 0 else (2, 1)
        got = {}
        for n in order:
            got[n] = _procs(n, cfg["steps"], 100 * r + 10 * n)
        one.append(got[1])
        two.append(got[2])
        ratios.append(got[2] / got[1])
        if cfg.get("burn_s"):  # the control right after, same order
            b = {n: report.busy_loop_rate(n, cfg["burn_s"]) for n in order}
            burn_ratios.append(b[2] / b[1])
    vec1, vec2, vratios = [], [], []
    if cfg["vec"]:
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        d1 = DummyVecEnv([_make_env])
        s2 = SubprocVecEnv([_make_env, _make_env], start_method="spawn")
        d1.seed(1)
        s2.seed(2)
        d1.reset()
        s2.reset()
        rng = np.random.default_rng(0)
        _vec(d1, 5, rng)
        _vec(s2, 5, rng)
        for r in range(cfg["repeats"]):
            if r % 2 == 0:
                a, b = _vec(d1, cfg["steps"], rng), _vec(s2, cfg["steps"], rng)
            else:
                b, a = _vec(s2, cfg["steps"], rng), _vec(d1, cfg["steps"], rng)
            vec1.append(a)
            vec2.append(b)
            vratios.append(b / a)
        d1.close()
        s2.close()
    g = _gradient_step_s(cfg["grad_steps"])
    learn_per_step = _real_learn(cfg["learn_steps"]) if cfg["learn_steps"] else None
    r1, r2 = float(np.median(one)), float(np.median(two))
    rv2 = float(np.median(vec2)) if vec2 else None
    gs = g["median"]
    est1 = K_PAPER / r1 + K_PAPER * gs
    est2 = K_PAPER / r2 + K_PAPER * gs
    est2v = K_PAPER / rv2 + K_PAPER * gs if rv2 else None
    ratio = report.spread(ratios)
    burn = report.spread(burn_ratios) if burn_ratios else None
    rel = report.spread([r / b for r, b in zip(ratios, burn_ratios)]) if burn_ratios else None
    vratio = report.spread(vratios) if vratios else None
    pred_per_step = 1 / r1 + gs
    res: dict[str, Any] = {
        "title": "Highway-fast-v0 sampling: 1 vs 2 environments in parallel, chunk time for k = 10,000",
        "budget": budget, "machine": machine, "config": cfg, "command": f"python bench/highway_sampling.py --budget {budget}",
        "steps_per_s_1proc": report.spread(one), "steps_per_s_2proc": report.spread(two), "ratio_2proc": ratio,
        "steps_per_s_vec1": report.spread(vec1) if vec1 else None,
        "steps_per_s_subproc2": report.spread(vec2) if vec2 else None, "ratio_subproc2": vratio,
        "gradient_step_s": g, "real_learn_s_per_step": learn_per_step,
        "burn_ratio_2proc": burn, "ratio_relative_to_burn": rel,
        "cpu_share_1proc": report.spread(CPU_SHARE[1]), "cpu_share_2proc": report.spread(CPU_SHARE[2]),
        "chunk_estimate_s": {"1_env": est1, "2_procs": est2, "2_subprocvecenv": est2v},
        "tables": [
            {"title": f"Env steps/s (random actions, {cfg['steps']} steps per measure, {cfg['repeats']} interleaved repeats)",
             "columns": ["setup", "1 env steps/s", "2 envs steps/s (total)", "ratio 2/1 per repeat"],
             "rows": [["separate processes", report.spread(one), report.spread(two), ratio]]
             + ([["DummyVecEnv(1) vs SubprocVecEnv(2)", report.spread(vec1), report.spread(vec2), vratio]]
                if vec1 else [])},
            {"title": "Control: the same 1 vs 2 processes running a pure-Python busy loop, right after each highway pair",
             "columns": ["measure", "value"],
             "rows": [["busy loop: 2 procs / 1 proc (what the machine gives 2 processes now; ideal 2)", burn],
                      ["highway ratio / busy-loop ratio (1 = highway scales as well as the machine allows)", rel]]},
            {"title": "Where the time goes: CPU time / wall time of each stepping process (1 = a whole core)",
             "columns": ["setup", "CPU share per process", "load at start (1, 5, 15 min)"],
             "rows": [["1 process", report.spread(CPU_SHARE[1]), machine.get("loadavg")],
                      ["2 processes", report.spread(CPU_SHARE[2]), machine.get("loadavg")]]},
            {"title": "Chunk time for k = 10,000 (estimate = k / steps/s + k × gradient step)",
             "columns": ["setup", "env s", "gradient s", "chunk s", "chunk min"],
             "rows": [["1 env", K_PAPER / r1, K_PAPER * gs, est1, est1 / 60],
                      ["2 envs (processes)", K_PAPER / r2, K_PAPER * gs, est2, est2 / 60]]
             + ([["2 envs (SubprocVecEnv)", K_PAPER / rv2, K_PAPER * gs, est2v, est2v / 60]] if rv2 else [])},
            {"title": "DQN gradient step (batch 32, [256, 256], 1 torch thread) and a real DQN.learn check",
             "columns": ["measure", "value"],
             "rows": [["gradient step s", g],
                      ["predicted s/step, 1 env (1/steps/s + gradient)", pred_per_step],
                      [f"real DQN.learn({cfg['learn_steps']}) s/step, 1 env", learn_per_step],
                      ["real DQN.learn → k = 10,000 chunk s", learn_per_step * K_PAPER if learn_per_step else None]]},
        ],
        "targets": [{"item": "2 envs / 1 env steps/s (processes)", "target": "≥ 1.7", "measured": ratio,
                     "met": bool(ratio["median"] >= 1.7)}]
        + ([{"item": "2 envs / 1 env steps/s (SubprocVecEnv)", "target": "≥ 1.7", "measured": vratio,
             "met": bool(vratio["median"] >= 1.7)}] if vratio else []),
        "notes": [
            "Steps/s are medians over interleaved repeats on a shared 2-core machine (the machine block records "
            "its load); the ratio is taken per repeat, then its median.",
            "The busy-loop control measures what 2 processes can get from the machine at that moment: if it is far "
            "below 2, the ≥ 1.7 target is out of reach for any code, and highway ratio / control ratio says how much "
            "of what was available the env used.",
            "Two envs in parallel cannot exceed 2× on 2 cores, and any other process running (other users' tests, "
            "the parent waiting on pipes for SubprocVecEnv) takes from the second core.",
            "The gradient step is timed on synthetic transitions in SB3's plain ReplayBuffer; ITERS uses "
            "ShapingReplayBuffer (same sampling plus the stored windows), so the real chunk is slightly slower; "
            "shaping (shaping_overhead) is not included here.",
            "This bench's chunk model is plain SB3's order (gradient steps after each vec-step, the env processes "
            "idle meanwhile); the product's chunks run them while the env processes step (core/vec_overlap.py), "
            "measured by bench/vec_env_chunk.py.",
        ],
    }
    if learn_per_step:
        res["notes"].append(f"Real DQN.learn with 1 env: {learn_per_step * 1e3:.1f} ms/step vs predicted "
                            f"{pred_per_step * 1e3:.1f} ms/step (the rest is SB3's per-step Python: action "
                            "selection, replay add, callbacks).")
    res["seconds"] = time.perf_counter() - t_start
    report.write_result(NAME, res, out)
    return res


def main(argv: Sequence[str] | None = None) -> None:
    a = report.bench_args(__doc__.split("\n")[0], argv)
    res = run(a.budget, a.out)
    for t in res["tables"]:
        print(t["title"])
        for row in t["rows"]:
            print("   ", [report._cell(c) for c in row])


if __name__ == "__main__":
    main()
