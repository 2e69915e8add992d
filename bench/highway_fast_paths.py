"""Highway env steps with the exact fast paths (core/envs/highway_fast.py) against highway-env's own code.

Both arms step the product's Highway env (``highway-fast-v0``, 4 lanes, Kinematics observation) with the
same random actions and seeds, interleaved (the order alternates per repeat), in this process:

* ``env``: bare env steps (``steps`` per repeat, resets included): CPU ms per step;
* ``chunk``: a DQN chunk of ``k`` transitions on the shaped env stack as a 1-env chunk trains it
  (``training.train_chunk``, torch at 1 thread): CPU seconds.

Both arms give the same transitions bit for bit (tests/core/test_highway_fast.py); here only the time
differs. Writes ``bench/results/highway_fast_paths.json``.

    python bench/highway_fast_paths.py --budget reduced      # 3 repeats, 300 env steps, k = 500
"""
from __future__ import annotations

import sys
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import bench_args, spread, write_result  # noqa: E402

BUDGETS = {"smoke": (1, 100, 100), "reduced": (3, 300, 500), "full": (5, 1000, 2000)}  # repeats, steps, k


def env_ms_per_step(fast: bool, steps: int, seed: int) -> float:
    from iters.core.envs.highway import make_env

    env = make_env(fast_paths=fast)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    t = time.process_time()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(0, 5)))
        if term or trunc:
            env.reset()
    env.close()
    return (time.process_time() - t) / steps * 1e3


def chunk_cpu_s(fast: bool, k: int, seed: int) -> float:
    from iters.core import training
    from iters.core.encoding import WindowCodec
    from iters.core.envs import highway
    from iters.core.envs.registry import get_task
    from iters.core.reward_model import RewardModel

    task = replace(get_task("highway"), make_env=partial(highway.make_env, fast_paths=fast))
    codec = WindowCodec(task, task.defaults["l"])
    env = training.make_shaped_env(task, {}, codec, RewardModel(codec.size, seed=seed), 2.0, seed)
    model = training.build_model(task, env, seed)
    t = time.process_time()
    training.train_chunk(model, k, 1)
    return time.process_time() - t


def main() -> None:
    a = bench_args(__doc__.splitlines()[0])
    repeats, steps, k = BUDGETS[a.budget]
    from iters.core.reward_model import configure_torch_threads

    configure_torch_threads(1)
    t0 = time.perf_counter()
    env_ms: dict[bool, list[float]] = {False: [], True: []}
    chunk_s: dict[bool, list[float]] = {False: [], True: []}
    for r in range(repeats):
        for fast in ((False, True) if r % 2 == 0 else (True, False)):
            env_ms[fast].append(env_ms_per_step(fast, steps, r))
        for fast in ((True, False) if r % 2 == 0 else (False, True)):
            chunk_s[fast].append(chunk_cpu_s(fast, k, r))
        print(f"repeat {r}: env ms/step own {env_ms[False][-1]:.1f} fast {env_ms[True][-1]:.1f}; chunk CPU s "
              f"own {chunk_s[False][-1]:.1f} fast {chunk_s[True][-1]:.1f}", flush=True)
    env_ratio = spread(np.array(env_ms[False]) / np.array(env_ms[True]))
    chunk_ratio = spread(np.array(chunk_s[False]) / np.array(chunk_s[True]))
    write_result("highway_fast_paths", {
        "title": "Highway env steps and a 1-env chunk: exact fast paths vs highway-env's own code",
        "budget": a.budget, "seconds": time.perf_counter() - t0,
        "config": {"repeats": repeats, "env_steps": steps, "k": k, "torch_threads": 1},
        "tables": [{"title": "CPU time per arm (median [min–max]) and own / fast per repeat", "columns": [
            "measure", "highway-env's own", "fast paths", "own / fast"], "rows": [
            ["env step ms", spread(env_ms[False]), spread(env_ms[True]), env_ratio],
            [f"chunk of k = {k} CPU s", spread(chunk_s[False]), spread(chunk_s[True]), chunk_ratio]]}],
        "targets": [],
        "notes": ["CPU time (process_time) of this process; both arms give the same transitions bit for bit "
                  "(tests/core/test_highway_fast.py).",
                  "The chunk arm is 1 env in this process (the product's Highway chunk steps 2 env processes, "
                  "where each env process gains what the env step arm shows)."],
        "raw": {"env_ms_own": env_ms[False], "env_ms_fast": env_ms[True], "chunk_s_own": chunk_s[False],
                "chunk_s_fast": chunk_s[True]},
    }, a.out)


if __name__ == "__main__":
    main()
