"""The layout of a run's work directory, in one place (pure paths; no I/O, no torch)::

    config.json
    feedback/iter_0/buffer.npz        B⁽⁰⁾
    ckpt/iter_<i>/                    DQN + replay buffer after chunk i
    summary/iter_<i>.pkl              top-m trajectories of policy i
    eval/iter_<i>.json                evaluation of policy i
    feedback/iter_<i>/                buffer.npz, rs.pt, result.json after the feedback of iteration i
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RunDir:
    """A run's work directory; ``RunDir.of(artifacts_dir, run_id)`` is where the worker keeps run ``run_id``."""

    root: Path

    def __init__(self, root: str | os.PathLike) -> None:
        object.__setattr__(self, "root", Path(root))

    @classmethod
    def name_of(cls, run_id: int) -> str:
        return f"run_{int(run_id)}"

    @classmethod
    def of(cls, artifacts_dir: str | os.PathLike, run_id: int) -> "RunDir":
        return cls(Path(artifacts_dir) / cls.name_of(run_id))

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    def checkpoint(self, i: int) -> Path:
        return self.root / "ckpt" / f"iter_{i}"

    def feedback(self, i: int) -> Path:
        return self.root / "feedback" / f"iter_{i}"

    def summary(self, i: int) -> Path:
        return self.root / "summary" / f"iter_{i}.pkl"

    def evaluation(self, i: int) -> Path:
        return self.root / "eval" / f"iter_{i}.json"
