"""Shaping overhead: wall-clock of a shaped DQN chunk over an unshaped one, same env and k, interleaved.

unshaped = plain SB3 DQN on the task env (standard ReplayBuffer);
shaped   = the ITERS stack as a chunk trains: ShapedReward (the l suffix windows every step, λ ≠ 0)
           + ShapingReplayBuffer (stores R_env and windows, adds the R_s term to new rows in batches:
           ``deferred_shaping``) + the relabel pass a chunk starts with;
eager    = the same stack with the R_s forward over the l windows inside every env step (no deferral),
           for comparison.
All three train through ``training.train_chunk`` (the chunk's ε schedule). Repeats rotate the order so
machine noise hits all alike. Writes
bench/results/shaping_overhead.json. ``--quick`` (budget reduced): k=2000, 3 repeats; full: k=10000, 5.
Highway (highway-fast-v0, ~30 steps/s here) runs a tenth of k, and 300 instead of 3,000 bare env steps.
"""
from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.reward_model import RewardModel, configure_torch_threads
from iters.core import training
from iters.core.training import build_model, make_shaped_env

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import chunk_bench_args, spread, write_result  # noqa: E402


def unshaped_chunk(task, k: int, seed: int) -> tuple[float, float]:
    """(wall s, process CPU s) of plain DQN.learn(k)."""
    from stable_baselines3.common.monitor import Monitor
    env = Monitor(task.make_env(**(task.defaults.get("env_kwargs") or {})))
    model = build_model(task, env, seed, relabelling=False)
    t, c = time.perf_counter(), time.process_time()
    training.train_chunk(model, k, 1)
    return time.perf_counter() - t, time.process_time() - c


@contextmanager
def _eager(_model):
    yield


def shaped_chunk(task, k: int, seed: int, l: int, eager: bool = False) -> tuple[float, float, float]:
    """(wall s, process CPU s, relabel wall s) of the ITERS stack's chunk of k + one relabel pass."""
    codec = WindowCodec(task, l)
    rs = RewardModel(codec.size, seed=seed)
    env = make_shaped_env(task, task.defaults.get("env_kwargs"), codec, rs, 0.1, seed)
    model = build_model(task, env, seed)
    deferred = training.deferred_shaping
    training.deferred_shaping = _eager if eager else deferred
    try:
        t, c = time.perf_counter(), time.process_time()
        training.train_chunk(model, k, 1)
        learn, cpu = time.perf_counter() - t, time.process_time() - c
    finally:
        training.deferred_shaping = deferred
    t = time.perf_counter()
    model.replay_buffer.relabel(rs, 0.1)
    return learn, cpu, time.perf_counter() - t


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
    a, k, repeats = chunk_bench_args(__doc__.splitlines()[0], ["gridworld", "inventory", "highway"])
    configure_torch_threads(1)
    t_start = time.perf_counter()
    envs: dict[str, dict] = {}
    ks: dict[str, int] = {}
    for name in a.envs:
        task = get_task(name)
        l = task.defaults["l"]
        # highway-fast-v0 steps ~100× slower than GridWorld: a tenth of k keeps the budget (see docstring)
        k_env = ks[name] = max(100, k // 10) if name == "highway" else k
        times: dict[str, list[float]] = {"u": [], "s": [], "e": []}
        cpu: dict[str, list[float]] = {"u": [], "s": [], "e": []}
        relabel: list[float] = []
        order = ("u", "s", "e")
        for r in range(repeats):
            for v in order[r % 3:] + order[: r % 3]:
                if v == "u":
                    wt, ct = unshaped_chunk(task, k_env, r)
                else:
                    wt, ct, rt = shaped_chunk(task, k_env, r, l, eager=(v == "e"))
                    if v == "s":
                        relabel.append(rt)
                times[v].append(wt)
                cpu[v].append(ct)
            print(f"{name} repeat {r}: unshaped {times['u'][-1]:.2f}s shaped {times['s'][-1]:.2f}s "
                  f"(+relabel {relabel[-1]:.3f}s) eager {times['e'][-1]:.2f}s", flush=True)
        u = np.array(times["u"])
        ratios = np.array(times["s"]) / u
        ratios_rl = (np.array(times["s"]) + np.array(relabel)) / u
        envs[name] = {"l": l, "unshaped_s": spread(times["u"]), "shaped_s": spread(times["s"]),
                      "eager_s": spread(times["e"]), "relabel_s": spread(relabel), "ratio": spread(ratios),
                      "ratio_with_relabel": spread(ratios_rl), "eager_ratio": spread(np.array(times["e"]) / u),
                      "cpu_ratio": spread(np.array(cpu["s"]) / np.array(cpu["u"])),
                      "eager_cpu_ratio": spread(np.array(cpu["e"]) / np.array(cpu["u"])),
                      "raw": {"unshaped": times["u"], "shaped": times["s"], "eager": times["e"], "relabel": relabel,
                              "unshaped_cpu": cpu["u"], "shaped_cpu": cpu["s"], "eager_cpu": cpu["e"]}, "k": k_env,
                      **step_overhead(task, l, 300 if name == "highway" else 3000)}
    rows = [[n, e["unshaped_s"], e["shaped_s"], e["relabel_s"], e["ratio"], e["ratio_with_relabel"], e["cpu_ratio"],
             e["eager_s"], e["eager_ratio"], e["eager_cpu_ratio"], e["unshaped_us_per_step"], e["shaped_us_per_step"]]
            for n, e in envs.items()]
    targets = []
    for n, e in envs.items():
        med = e["ratio_with_relabel"]["median"]
        cpu = e["cpu_ratio"]["median"]
        targets.append({"item": f"shaped/unshaped chunk, {n}", "target": "<= 1.10", "measured": med,
                        "met": bool(med <= 1.10), "note": f"wall-clock, k={ks[n]}, {repeats} interleaved repeats, incl. "
                        f"relabel; CPU-time ratio {cpu:.3f}"})
    write_result("shaping_overhead", {
        "title": "Shaping overhead: shaped vs unshaped DQN chunk (side by side)", "budget": a.budget,
        "seconds": time.perf_counter() - t_start, "config": {"k": ks, "repeats": repeats, "torch_threads": 1,
                                                           "lmbda": 0.1, "envs": a.envs},
        "envs": envs,
        "tables": [{"title": "wall-clock per chunk (s) and ratio", "columns": [
            "env", "unshaped s", "shaped s", "relabel s", "ratio", "ratio incl. relabel", "CPU-time ratio",
            "eager s", "eager ratio", "eager CPU-time ratio", "env step µs (unshaped)",
            "env step µs (shaped, R_s in the step)"], "rows": rows}],
        "targets": targets,
        "notes": ["unshaped = plain SB3 DQN + ReplayBuffer on the task env; shaped = ShapedReward (the l suffix "
                  "windows every step) + ShapingReplayBuffer adding the R_s term in batches (deferred_shaping), plus "
                  "one relabel pass over the filled buffer; eager = the R_s forward over the l windows in every env "
                  "step instead (no deferral). All through training.train_chunk; torch and BLAS at 1 thread.",
                  "Repeats alternate the order (U,S then S,U) so load changes on the shared machine hit both.",
                  "env step µs: the env stack alone with random actions, no learning (where the overhead lives).",
                  "CPU-time ratio (process_time) is the steadier figure when the shared machine is oversubscribed: "
                  "wall-clock then mostly measures waiting for a core."],
    }, a.out)
    print(f"wrote {Path(a.out) / 'shaping_overhead.json'}")


if __name__ == "__main__":
    main()
