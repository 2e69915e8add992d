"""Denormal floats in a long run's optimizer state: chunks with torch's flush-to-zero off vs on, side by side.

Adam's moments of weights whose gradient is (nearly) always zero — units fed by a constant input, dead
ReLUs — decay by β per step into the denormal range (below 1.18e-38 in float32), where x86 arithmetic is
several times slower. ``configure_torch_threads`` therefore turns flush-to-zero on in every process that
trains. The bench trains a DQN at the task's defaults (``training.build_model``: its DQN settings, SB3's
buffer, no shaping) for ``--warm`` steps with denormals kept, counts the denormal elements of its
optimizer state, then trains chunks of ``--k`` steps from that same checkpoint with flush-to-zero off and
on, alternating the arms (off, on, then on, off ...), and compares their CPU time per repeat.

    python bench/denormals.py                       # GridWorld, 60,000 warm-up steps, k = 3,000, 4 repeats
    python bench/denormals.py --budget smoke        # 2,000 warm-up steps, k = 300, 1 repeat (the test's)
"""
from __future__ import annotations

import io
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import bench_args, bench_command, machine_info, write_result  # noqa: E402

NAME = "denormals"
FLT_MIN = float(np.finfo(np.float32).tiny)  # the smallest normal float32
BUDGETS = {"smoke": (2000, 300, 1), "reduced": (60000, 3000, 4), "full": (100000, 5000, 6)}


def denormal_share(model_zip: Path) -> tuple[float, int]:
    """Share of the optimizer's moment elements that are denormal, and the optimizer's step."""
    with zipfile.ZipFile(model_zip) as z:
        state = torch.load(io.BytesIO(z.read("policy.optimizer.pth")), weights_only=False)["state"]
    total = tiny = step = 0
    for s in state.values():
        step = int(s["step"])
        for key in ("exp_avg", "exp_avg_sq"):
            a = s[key].abs()
            total += a.numel()
            tiny += int(((a > 0) & (a < FLT_MIN)).sum())
    return tiny / max(total, 1), step


def main() -> None:
    def extra(ap: Any) -> None:
        ap.add_argument("--env", default="gridworld")
        ap.add_argument("--warm", type=int, default=None, help="steps trained before the timed chunks")
        ap.add_argument("--k", type=int, default=None, help="steps per timed chunk")
        ap.add_argument("--repeats", type=int, default=None)
    a = bench_args(__doc__.splitlines()[0], extra=extra)
    warm, k, repeats = (v if v is not None else d for v, d in zip((a.warm, a.k, a.repeats), BUDGETS[a.budget]))
    from stable_baselines3 import DQN
    from stable_baselines3.common.monitor import Monitor

    from iters.core import training
    from iters.core.envs.registry import get_task

    t_all = time.perf_counter()
    start_machine = machine_info()
    task = get_task(a.env)

    def make_env() -> Monitor:
        return Monitor(task.make_env(**(task.env_kwargs or {})))

    model = training.build_model(task, make_env(), seed=0, relabelling=False)
    torch.set_flush_denormal(False)  # after build_model, which turns it on: the warm-up keeps its denormals
    model.learn(warm)
    rows, ratios = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "warm.zip"
        model.save(path)
        share, step = denormal_share(path)
        for rep in range(repeats):
            cpu: dict[bool, float] = {}
            for flush in ((False, True) if rep % 2 == 0 else (True, False)):
                m = DQN.load(path, env=make_env(), device="cpu")
                training.use_foreach_optimizer(m)
                m.learning_starts = 0  # the checkpoint has no replay buffer: learn from the first steps
                torch.set_flush_denormal(flush)
                c0 = time.process_time()
                m.learn(k, reset_num_timesteps=False)
                cpu[flush] = time.process_time() - c0
            ratios.append(cpu[False] / cpu[True])
            rows.append([rep, cpu[False], cpu[True], ratios[-1]])
            print(f"repeat {rep}: flush off {cpu[False]:.2f} s, on {cpu[True]:.2f} s CPU, off/on {ratios[-1]:.3f}",
                  flush=True)
    torch.set_flush_denormal(True)
    med = float(np.median(ratios))
    write_result(NAME, {
        "title": "Denormal floats in the optimizer state: chunks with flush-to-zero off vs on (side by side)",
        "budget": a.budget, "seconds": time.perf_counter() - t_all, "machine": start_machine,
        "command": bench_command("bench/denormals.py"),
        "config": {"env": a.env, "warm": warm, "k": k, "repeats": repeats, "torch_threads": torch.get_num_threads()},
        "denormal_share": share, "optimizer_step": step, "ratios": ratios,
        "tables": [{"title": f"{a.env}: chunks of {k:,} steps from one checkpoint after {warm:,} steps "
                             f"({100 * share:.1f} % of Adam's moment elements denormal)",
                    "columns": ["repeat", "flush off: CPU s", "flush on: CPU s", "off / on"], "rows": rows}],
        "targets": [{"item": f"{a.env}: chunk CPU time with denormals kept / flushed to zero",
                     "target": "> 1 (informative)", "measured": round(med, 3), "met": med > 1,
                     "note": f"median over {repeats} repeats (range {min(ratios):.3f}–{max(ratios):.3f})"}],
        "notes": ["Both arms load the same checkpoint and train the same steps; only torch.set_flush_denormal "
                  "differs. CPU time of this process (the env steps in it too)."],
    }, a.out)


if __name__ == "__main__":
    main()
