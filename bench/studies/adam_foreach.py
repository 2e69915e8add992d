"""DQN chunk with Adam's multi-tensor (foreach) update vs torch's CPU default (per parameter), interleaved.

Both arms are ``build_model`` on the task env (reference DQN: 256×256, batch 32, one gradient step per env
step) with the same seed; "per-parameter" switches ``foreach`` off again before training. Reports the
wall-clock and CPU-time ratio foreach / per-parameter and whether the two trained Q-networks are bitwise
equal. Writes bench/results/adam_foreach.json. ``--quick``: k=2000, 3 repeats; full: k=10000, 5.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.monitor import Monitor

from iters.core.envs.registry import get_task
from iters.core.reward_model import configure_torch_threads
from iters.core.training import build_model, train_chunk

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # bench/, for report
from report import chunk_bench_args, spread, write_result  # noqa: E402


def chunk(task, k: int, seed: int, foreach: bool) -> tuple[float, float, dict[str, torch.Tensor]]:
    """(wall s, process CPU s, trained policy state) of one k-step chunk."""
    model = build_model(task, Monitor(task.make_env(**(task.defaults.get("env_kwargs") or {}))), seed)
    for group in model.policy.optimizer.param_groups:
        group["foreach"] = foreach
    t, c = time.perf_counter(), time.process_time()
    train_chunk(model, k, 1)
    return time.perf_counter() - t, time.process_time() - c, model.policy.state_dict()


def main() -> None:
    a, k, repeats = chunk_bench_args(__doc__.splitlines()[0], ["gridworld", "inventory"])
    configure_torch_threads(1)
    t_start = time.perf_counter()
    envs: dict[str, dict] = {}
    for name in a.envs:
        task = get_task(name)
        wall: dict[bool, list[float]] = {True: [], False: []}
        cpu: dict[bool, list[float]] = {True: [], False: []}
        equal = []
        for r in range(repeats):
            states = {}
            for foreach in ((True, False) if r % 2 == 0 else (False, True)):
                w, c, states[foreach] = chunk(task, k, r, foreach)
                wall[foreach].append(w)
                cpu[foreach].append(c)
            equal.append(all(torch.equal(states[True][p], states[False][p]) for p in states[True]))
            print(f"{name} repeat {r}: foreach {wall[True][-1]:.2f}s per-parameter {wall[False][-1]:.2f}s "
                  f"bitwise equal {equal[-1]}", flush=True)
        envs[name] = {"k": k, "foreach_s": spread(wall[True]), "per_parameter_s": spread(wall[False]),
                      "ratio": spread(np.array(wall[True]) / np.array(wall[False])),
                      "cpu_ratio": spread(np.array(cpu[True]) / np.array(cpu[False])),
                      "bitwise_equal": all(equal), "raw": {"foreach": wall[True], "per_parameter": wall[False],
                                                           "foreach_cpu": cpu[True], "per_parameter_cpu": cpu[False]}}
    rows = [[n, e["per_parameter_s"], e["foreach_s"], e["ratio"], e["cpu_ratio"], e["bitwise_equal"]]
            for n, e in envs.items()]
    write_result("adam_foreach", {
        "title": "Adam foreach vs per-parameter update: one DQN chunk (side by side)", "budget": a.budget,
        "seconds": time.perf_counter() - t_start, "config": {"k": k, "repeats": repeats, "torch_threads": 1,
                                                           "envs": a.envs, "torch": torch.__version__},
        "envs": envs,
        "tables": [{"title": "wall-clock per chunk (s), ratio foreach / per-parameter", "columns": [
            "env", "per-parameter s", "foreach s", "ratio", "CPU-time ratio", "Q-network bitwise equal"],
            "rows": rows}],
        "notes": ["Same seed per repeat in both arms; repeats alternate the order so load changes hit both.",
                  "build_model and load_checkpoint switch foreach on (iters.core.training.use_foreach_optimizer)."],
    }, a.out)
    print(f"wrote {Path(a.out) / 'adam_foreach.json'}")


if __name__ == "__main__":
    main()
