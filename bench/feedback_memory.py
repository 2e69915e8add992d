"""Peak memory and time of one feedback phase at a large B, through the product's own ``loop.apply_feedback``.

A run directory is prepared with a B⁽⁰⁾ of ``--windows`` random GridWorld windows (M = 0; window size 36,
the largest layout with Highway's) and one GridWorld mark (4 turns, action explanation, p = 10,000). Each
refit mode then runs ``loop.apply_feedback`` in a fresh process (what a worker's pool child does after a
submit: load B, augment, Algorithm 1, refit R_s, save), so the kernel's peak RSS of that process (VmHWM)
is its own. Reported: peak RSS, the RSS before the phase (interpreter + torch + SB3 imported), the size of
B's windows, and the phase's time split.

    python bench/feedback_memory.py --windows 1000000
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import bench_args, bench_command, machine_info, write_result  # noqa: E402

NAME = "feedback_memory"

CHILD = r"""
import json, sys, time
from pathlib import Path
import numpy as np
sys.path.insert(0, {bench!r})
import report
from iters.core import loop
from iters.core.explanations import ActionExplanation
from iters.core.spec import Trajectory

wd, mode = sys.argv[1], sys.argv[2]
cfg = loop.RunConfig(env="gridworld", workdir=wd, rs_fit=mode, seed=0)
states = np.tile(np.array([[1, 1, 3, 3, 0]], np.float32), (9, 1))
states[:, 4] = np.arange(9) % 4
traj = Trajectory(states=states, actions=np.array([0, 1, 1, 1, 1, 0, 0, 0]), env_rewards=np.zeros(8),
                  true_rewards=np.zeros(8), train_rewards=np.zeros(8), frames=[{{}}] * 9, info={{}})
before = report.rss_mb()
report.peak_rss_reset()
t0 = time.perf_counter()
res = loop.apply_feedback(cfg, 1, [(traj, 1, 4, ActionExplanation())])
print(json.dumps({{"seconds": time.perf_counter() - t0, "rss_before_mb": before,
                  "peak_rss_mb": report.peak_rss_mb(), **{{k: res.get(k) for k in (
                  "buffer_size", "fit_seconds", "augment_seconds", "buffer_seconds", "epochs", "rows_trained",
                  "fit_threads", "val_loss", "rs_marked_mean", "rs_unmarked_mean")}}}}))
"""


def prepare(wd: Path, windows: int) -> float:
    """B⁽⁰⁾ of ``windows`` random GridWorld windows in ``wd``; returns their size in MiB."""
    import numpy as np

    from iters.core import loop
    from iters.core.buffer import FeedbackBuffer
    from iters.core.encoding import WindowCodec, random_states
    from iters.core.envs.registry import get_task

    task = get_task("gridworld")
    codec = WindowCodec(task, 5)
    rng = np.random.default_rng(0)
    buf = FeedbackBuffer(codec, capacity=windows)
    for s in range(0, windows, 100_000):
        q = min(100_000, windows - s)
        w = np.empty((q, codec.size), np.float32)
        w[:, :6 * 5] = random_states((q, 6), task.lows, task.highs, task.discrete_mask, rng).reshape(q, -1)
        w[:, 30:35] = rng.integers(0, 2, (q, 5))
        w[:, 35] = 5
        buf.add_initial(w)
    buf.save(wd / "feedback" / "iter_0" / "buffer.npz")
    (wd / "feedback" / "iter_0" / "result.json").write_text(json.dumps({"iteration": 0, "buffer_size": windows}))
    loop._write_json(wd / "config.json", {"env": "gridworld"})
    return buf.windows.nbytes / 2**20


def main() -> None:
    def extra(ap):  # noqa: ANN001
        ap.add_argument("--windows", type=int, default=None)
        ap.add_argument("--modes", nargs="+", default=["incremental", "full"])
    a = bench_args(__doc__.splitlines()[0], extra=extra)
    windows = a.windows or {"smoke": 20_000, "reduced": 1_000_000, "full": 1_000_000}[a.budget]
    start = machine_info()
    t_all = time.perf_counter()
    rows = []
    for mode in a.modes:
        with tempfile.TemporaryDirectory() as tmp:
            wd = Path(tmp)
            b_mb = prepare(wd, windows)
            out = subprocess.run([sys.executable, "-c", CHILD.format(bench=str(Path(__file__).parent)), str(wd), mode],
                                 check=True, capture_output=True, text=True)
            r = {"mode": mode, "windows_mb": b_mb, **json.loads(out.stdout.strip().splitlines()[-1])}
            print(r, flush=True)
            rows.append(r)
    cols = ["rs_fit", "|B| after", "B windows MiB", "RSS before MiB", "peak RSS MiB", "peak − before MiB",
            "phase s", "fit s", "epochs", "rows trained", "fit threads"]
    table = [[r["mode"], r["buffer_size"], r["windows_mb"], r["rss_before_mb"], r["peak_rss_mb"],
              r["peak_rss_mb"] - r["rss_before_mb"], r["seconds"], r["fit_seconds"], r["epochs"], r["rows_trained"],
              r["fit_threads"]] for r in rows]
    targets = [{"item": f"peak RSS of a feedback phase at |B| = {rows[0]['buffer_size']:,} ({r['mode']} refit)",
                "target": "recorded; no copy of B beyond what the fit needs", "measured": round(r["peak_rss_mb"]),
                "met": None, "note": f"{r['peak_rss_mb'] - r['rss_before_mb']:.0f} MiB over the "
                                     f"{r['rss_before_mb']:.0f} MiB before the phase; B's windows {r['windows_mb']:.0f} MiB"}
               for r in rows]
    write_result(NAME, {"title": "Peak memory of one feedback phase at a large B (loop.apply_feedback)",
                        "budget": a.budget, "seconds": time.perf_counter() - t_all, "machine": start,
                        "command": bench_command("bench/feedback_memory.py"),
                        "config": {"windows": windows, "env": "gridworld", "p": 10000},
                        "tables": [{"title": f"one GridWorld mark on a B⁽⁰⁾ of {windows:,} random windows",
                                    "columns": cols, "rows": table}],
                        "targets": targets, "rows": rows}, a.out)


if __name__ == "__main__":
    main()
