"""Shaping overhead: wall-clock of a shaped DQN chunk over an unshaped one, same env and k, interleaved.

unshaped = plain SB3 DQN on the task env (standard ReplayBuffer);
shaped   = the ITERS stack: ShapedReward (R_s forward over the l suffix windows every step, λ ≠ 0)
           + ShapingReplayBuffer (stores R_env and windows) + the relabel pass a chunk starts with.
Repeats alternate the order (U,S / S,U ...) so machine noise hits both alike. Writes
bench/results/shaping_overhead.json. ``--quick``: k=2000, 3 repeats, gridworld + inventory.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.reward_model import RewardModel, configure_torch_threads
from iters.core.training import dqn_kwargs_for, make_shaped_env, build_model

OUT = Path(__file__).parent / "results" / "shaping_overhead.json"


def unshaped_chunk(task, k: int, seed: int) -> float:
    from stable_baselines3 import DQN
    from stable_baselines3.common.monitor import Monitor
    env = Monitor(task.make_env(**(task.defaults.get("env_kwargs") or {})))
    model = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **dqn_kwargs_for(task))
    t = time.perf_counter()
    model.learn(k)
    return time.perf_counter() - t


def shaped_chunk(task, k: int, seed: int, l: int) -> tuple[float, float]:
    codec = WindowCodec(task, l)
    rs = RewardModel(codec.size, seed=seed)
    env = make_shaped_env(task, task.defaults.get("env_kwargs"), codec, rs, 0.1, seed)
    model = build_model(task, env, seed)
    t = time.perf_counter()
    model.learn(k)
    learn = time.perf_counter() - t
    t = time.perf_counter()
    model.replay_buffer.relabel(rs, 0.1)
    return learn, time.perf_counter() - t


def step_overhead(task, l: int, steps: int = 3000) -> dict[str, float]:
    """Env steps alone (random actions): µs per step unshaped vs shaped (no learning)."""
    codec = WindowCodec(task, l)
    res = {}
    for name, rs in (("unshaped", None), ("shaped", RewardModel(codec.size))):
        env = make_shaped_env(task, task.defaults.get("env_kwargs"), codec, rs, 0.1, 0)
        base = env.env  # Monitor(task env)
        target = env if rs is not None else base
        target.reset(seed=0)
        acts = np.random.default_rng(0).integers(0, task.n_actions, steps)
        t = time.perf_counter()
        for a in acts:
            _, _, term, trunc, _ = target.step(int(a))
            if term or trunc:
                target.reset()
        res[f"{name}_us_per_step"] = (time.perf_counter() - t) / steps * 1e6
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--k", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--envs", nargs="+", default=["gridworld", "inventory"])
    a = ap.parse_args()
    k = a.k or (2000 if a.quick else 10000)
    repeats = a.repeats or (3 if a.quick else 5)
    configure_torch_threads(1)
    results = {"date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "k": k, "repeats": repeats,
               "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                           "loadavg_start": os.getloadavg(), "torch_threads": 1}, "envs": {}}
    for name in a.envs:
        task = get_task(name)
        l = task.defaults["l"]
        u_times, s_times, relabel = [], [], []
        for r in range(repeats):
            order = ("u", "s") if r % 2 == 0 else ("s", "u")
            for v in order:
                if v == "u":
                    u_times.append(unshaped_chunk(task, k, r))
                else:
                    lt, rt = shaped_chunk(task, k, r, l)
                    s_times.append(lt)
                    relabel.append(rt)
            print(f"{name} repeat {r}: unshaped {u_times[-1]:.2f}s shaped {s_times[-1]:.2f}s (+relabel {relabel[-1]:.3f}s)",
                  flush=True)
        ratios = np.array(s_times) / np.array(u_times)
        ratios_rl = (np.array(s_times) + np.array(relabel)) / np.array(u_times)
        results["envs"][name] = {
            "l": l, "unshaped_s": u_times, "shaped_s": s_times, "relabel_s": relabel,
            "ratio_median": float(np.median(ratios)), "ratio_min": float(ratios.min()), "ratio_max": float(ratios.max()),
            "ratio_with_relabel_median": float(np.median(ratios_rl)),
            "ratio_of_medians": float(np.median(s_times) / np.median(u_times)),
            **step_overhead(task, l)}
        print(json.dumps(results["envs"][name], indent=1), flush=True)
    results["machine"]["loadavg_end"] = os.getloadavg()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=1))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
