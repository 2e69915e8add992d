"""What a mid-chunk checkpoint costs: its size and save / resume time at each task's defaults.

The model and the ShapingReplayBuffer are the product's (the task's DQN settings: buffer_size 15,000, l and
window size of the task, its n_envs capped at 2); the buffer is marked full (its arrays are allocated at
full size from the start, so a full buffer's file is what every checkpoint of a long run writes). The save
is ``chunk_checkpoint.save_partial`` (model + replay buffer + generator and env states, atomically); the
resume is ``chunk_checkpoint.resume`` onto a fresh env. The cost per transition assumes a checkpoint every
``DEFAULT_EVERY`` transitions.

    python bench/chunk_checkpoint.py --budget reduced        # 3 repeats, every task
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from iters.core import chunk_checkpoint, training
from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task

sys.path.insert(0, str(Path(__file__).resolve().parent))
import report  # noqa: E402

NAME = "chunk_checkpoint"


def measure(env_name: str, repeats: int, tmp: Path) -> list:
    task = get_task(env_name)
    n_envs = min(2, int(task.defaults.get("n_envs") or 1))
    codec = WindowCodec(task, int(task.defaults["l"]))
    env = training.make_train_env(task, {}, codec, None, 0.1, seed=0, n_envs=n_envs)
    try:
        model = training.build_model(task, env, 0, None)
        training.train_chunk(model, 2 * n_envs, 1)  # _last_obs and the env processes in use
        model.replay_buffer.full = True
        path = tmp / env_name / "partial_1"
        saves, loads = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            chunk_checkpoint.save_partial(model, path, 0)
            saves.append(time.perf_counter() - t0)
        size = sum(f.stat().st_size for f in path.iterdir()) / 2**20
        rb_size = (path / "replay_buffer.pkl").stat().st_size / 2**20
    finally:
        env.close()
    for _ in range(repeats):
        fresh = training.make_train_env(task, {}, codec, None, 0.1, seed=0, n_envs=n_envs)
        try:
            t0 = time.perf_counter()
            chunk_checkpoint.resume(path, fresh)
            loads.append(time.perf_counter() - t0)
        finally:
            fresh.close()
    save_s = report.spread(saves)
    return [env_name, n_envs, model.replay_buffer.buffer_size * n_envs, round(rb_size, 1), round(size, 1),
            report.fmt_spread(save_s), report.fmt_spread(report.spread(loads)),
            round(1000 * save_s["median"] / chunk_checkpoint.DEFAULT_EVERY, 3)]


def main() -> None:
    args = report.bench_args(__doc__.splitlines()[0])
    repeats = {"smoke": 1, "reduced": 3, "full": 5}[args.budget]
    envs = ["gridworld", "inventory"] if args.budget == "smoke" else ["gridworld", "inventory", "highway"]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [measure(e, repeats, Path(tmp)) for e in envs]
    payload = {
        "title": "Mid-chunk checkpoint: size and save / resume time",
        "budget": args.budget, "seconds": time.perf_counter() - t0,
        "config": {"repeats": repeats, "every": chunk_checkpoint.DEFAULT_EVERY},
        "tables": [{"title": "one checkpoint at the task's defaults (replay buffer full)",
                    "columns": ["env", "n_envs", "buffer transitions", "replay buffer MiB", "checkpoint MiB",
                                "save s", "resume s", f"save ms per transition (every {chunk_checkpoint.DEFAULT_EVERY})"],
                    "rows": rows}],
        "notes": ["save s / resume s: median [min–max] over the repeats, on the machine below (busy machines "
                  "inflate them)."],
    }
    print(report.write_result(NAME, payload, args.out))


if __name__ == "__main__":
    main()
