"""Fake core steps (no torch): GridWorld-shaped trajectories, call log, injectable failures.

Importable as ``fakes:FakeSteps`` by a worker subprocess with ``PYTHONPATH=tests/worker``. Marks are
checked by the real core (:func:`iters.core.augment.augment_marks`, a few copies each), so a mark the
core cannot use raises its ``MarkRejected``. ``FAKE_CALL_LOG`` names a file that gets one line per
finished chunk or feedback (``train 1``), ``FAKE_FEEDBACK_S`` makes each feedback take that long.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from iters.core.envs.registry import get_task
from iters.core.spec import Trajectory
from iters.store.models import Run


class FakeSteps:
    """Stands in for iters.core.loop: records calls, makes GridWorld-shaped trajectories, no torch."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, int]] = []
        # FAKE_FAIL=train:1,feedback:2 -> the first n calls of that step raise (in a worker process)
        self.fail_next: dict[str, int] = {
            k: int(v) for k, v in (x.split(":") for x in os.environ.get("FAKE_FAIL", "").split(",") if x)}
        self.on_train: Callable[[int], None] | None = None
        self.fail_message = os.environ.get("FAKE_FAIL_MESSAGE", "")

    def _log_call(self, what: str, i: int) -> None:
        self.calls.append((what, i))
        if os.environ.get("FAKE_CALL_LOG"):
            with open(os.environ["FAKE_CALL_LOG"], "a") as f:
                f.write(f"{what} {i} {os.getpid()}\n")

    def _maybe_fail(self, what: str) -> None:
        if self.fail_next.get(what, 0) > 0:
            self.fail_next[what] -= 1
            raise RuntimeError(f"injected {what} failure{self.fail_message}")

    def task(self, env: str) -> Any:
        return get_task(env)

    def make_config(self, run: Run, workdir: Path) -> dict:
        return {"run": run.id, "k": run.k, "m": run.m, "l": run.l, "env": run.env, "workdir": workdir}

    def init_run(self, cfg: dict, progress: Callable[[str, int, int], Any] | None = None) -> None:
        self.calls.append(("init", 0))
        for done in range(4):
            if progress is not None:
                progress("b0", done, 3)

    def baselines(self, cfg: dict, cache_dir: Path, progress: Callable[[str, int, int], Any] | None = None) -> dict[str, dict]:
        self.calls.append(("baselines", 0))
        return {"m_env": {"env_return": -51.0}, "m_true": {"true_return": -5.5}}

    def train_chunk(self, cfg: dict, i: int, progress_cb: Callable[..., Any]) -> None:
        self._maybe_fail("train")
        if self.on_train:
            self.on_train(i)
        delay = float(os.environ.get("FAKE_TRAIN_S", "0")) / max(1, cfg["k"] // 100)
        for done in range(0, cfg["k"] + 1, 100):
            time.sleep(delay)
            progress_cb(done, cfg["k"])
        self._log_call("train", i)

    def summarize(self, cfg: dict, i: int, progress: Callable[[str, int, int], Any] | None = None) -> list[Trajectory]:
        rng = np.random.default_rng(i)
        out = []
        for _ in range(cfg["m"]):
            T = 8
            states = rng.integers(0, 5, size=(T + 1, 5)).astype(np.float32)
            states[:, 4] = rng.integers(0, 4, size=T + 1)
            actions = np.ones(T, dtype=np.int64)  # all turns: the GridWorld user marks 4 of them
            r = -np.zeros(T)
            out.append(Trajectory(states, actions, r, -np.ones(T), r, frames=[{}] * (T + 1)))
        return out

    def evaluate(self, cfg: dict, i: int, progress: Callable[[str, int, int], Any] | None = None) -> dict:
        if progress is not None:
            progress("evaluating", 5, 5)
        return {"env_return": -10.0 + i, "true_return": -20.0 + i}

    def apply_feedback(self, cfg: dict, i: int, marks: list, progress: Callable[[str, int, int], Any] | None = None) -> dict:
        from iters.core.augment import augment_marks
        from iters.core.encoding import WindowCodec

        self._maybe_fail("feedback")
        augment_marks(marks, WindowCodec(get_task(cfg["env"]), cfg["l"]), 4, np.random.default_rng(i))
        if progress is not None:
            progress("fitting", 1, 2)
        time.sleep(float(os.environ.get("FAKE_FEEDBACK_S", "0")))
        self._log_call("feedback", i)
        return {"buffer_size": 100 * (len(marks) + 1), "rs_loss": 0.5, "new_marks": len(marks)}
