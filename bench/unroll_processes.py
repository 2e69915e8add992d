"""A run's unroll (summary, evaluation, B⁽⁰⁾) stepped in 1 vs 2 env processes, Highway at its defaults.

``summary.unroll`` as the loop calls it for a Highway summary: ``episodes`` episodes of the product's
Highway env, 8 side by side, the train rewards shaped by an R_s (λ = 2), frames recorded; once in this
process (``processes = 1``) and once spread over env processes (``loop.unroll_processes``: as many as the
run's chunks use, at most one per CPU: 2 here), interleaved, the order alternating per repeat. Both arms
give the same trajectories bit for bit (tests/core/test_unroll_envs.py); the wall time includes starting
the env processes (from a forkserver started before the repeats, as a run's first chunk starts it). The actions are random (seeded), and each step also runs a fresh DQN's batched
forward pass, so the policy's cost in this process is charged as in a real unroll.

    python bench/unroll_processes.py --budget reduced     # 2 repeats of 30 episodes
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import bench_args, machine_info, spread, write_result  # noqa: E402

BUDGETS = {"smoke": (1, 4), "reduced": (2, 30), "full": (3, 50)}  # repeats, episodes


def unroll_seconds(processes: int, episodes: int, seed: int) -> tuple[float, int]:
    """Wall seconds of one Highway unroll and the env steps it took."""
    from iters.core import training
    from iters.core.encoding import WindowCodec
    from iters.core.envs.registry import get_task
    from iters.core.reward_model import new_reward_model
    from iters.core.summary import policy_act, unroll

    task = get_task("highway")
    codec = WindowCodec(task, task.defaults["l"])
    rs = new_reward_model(codec.size, "incremental", seed=seed)
    model = training.build_model(task, training.make_shaped_env(task, {}, codec, None, 0.0, seed), seed)
    greedy = policy_act(model, deterministic=True)
    rng = np.random.default_rng(seed)

    def act(obs: np.ndarray) -> np.ndarray:
        greedy(obs)  # the policy's cost per step, as in a real unroll
        return rng.integers(0, task.n_actions, size=obs.shape[0])

    t = time.perf_counter()
    trajs = unroll(task, {}, act, episodes, 1000 + seed, codec, rs, 2.0, processes=processes)
    return time.perf_counter() - t, sum(tr.length for tr in trajs)


def main() -> None:
    a = bench_args(__doc__.splitlines()[0])
    repeats, episodes = BUDGETS[a.budget]
    from iters.core.reward_model import configure_torch_threads

    configure_torch_threads(1)
    arms = (1, 2)
    t0 = time.perf_counter()
    unroll_seconds(2, 2, 99)  # starts this process's forkserver, as a run's first chunk does before it unrolls
    secs: dict[int, list[float]] = {p: [] for p in arms}
    steps: dict[int, list[int]] = {p: [] for p in arms}
    for r in range(repeats):
        for p in (arms if r % 2 == 0 else arms[::-1]):
            s, n = unroll_seconds(p, episodes, r)
            secs[p].append(s)
            steps[p].append(n)
        print(f"repeat {r}: " + ", ".join(f"{p} process(es) {secs[p][-1]:.1f} s" for p in arms), flush=True)
    assert steps[arms[0]] == steps[arms[1]], "the arms unrolled different episodes"
    speedup = spread(np.array(secs[arms[0]]) / np.array(secs[arms[1]]))
    write_result("unroll_processes", {
        "title": "Highway unroll (summary / evaluation / B⁽⁰⁾): 1 vs 2 env processes",
        "budget": a.budget, "seconds": time.perf_counter() - t0, "machine": machine_info(),
        "config": {"repeats": repeats, "episodes": episodes, "side_by_side": 8, "lmbda": 2.0, "processes": arms},
        "tables": [{"title": f"wall seconds of {episodes} episodes (median [min–max]) and the speed-up per repeat",
                    "columns": ["env processes", "seconds", "env steps", "ms per env step", "1 process / this"],
                    "rows": [[p, spread(secs[p]), int(np.median(steps[p])),
                              round(1e3 * float(np.median(secs[p])) / max(1, int(np.median(steps[p]))), 2),
                              speedup if p != 1 else 1.0] for p in arms]}],
        "targets": [],
        "notes": ["The product's Highway runs unroll in 2 env processes on this machine (loop.unroll_processes: "
                  "its chunks' env processes, at most one per CPU); GridWorld and Inventory, whose chunks step "
                  "in one process, unroll in this process as before.",
                  "Random seeded actions (both arms the same), each step charged a fresh DQN's forward pass; "
                  "M_env's and later policies drive longer episodes, not a different cost per step."],
        "raw": {"seconds": secs, "steps": steps},
    }, a.out)


if __name__ == "__main__":
    main()
