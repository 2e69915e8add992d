"""TensorBoard event files of a run, under ``workdir/tensorboard`` (:data:`iters.core.artifacts.TENSORBOARD_DIR`).

``dqn/``: SB3's own logger during every chunk (``rollout/ep_rew_mean`` of the shaped reward, ``train/loss``,
``rollout/exploration_rate``…), stepped by transitions, so the chunks make one curve. ``iters/``: per iteration
(the step is the iteration) the evaluation (``eval/env_return``, ``eval/true_return``, the task's metrics)
and what the feedback did (``feedback/marks``, ``feedback/buffer_size``, ``rs/train_loss``, ``rs/val_loss``,
``rs/marked_mean``…). Open with ``tensorboard --logdir <workdir>/tensorboard``.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from iters.core.artifacts import TENSORBOARD_DIR

__all__ = ["attach_sb3_logger", "close_sb3_logger", "log_evaluation", "log_feedback"]


def attach_sb3_logger(model: Any, workdir: str | Path) -> None:
    """Make the chunk's ``model.learn`` write SB3's logs as TensorBoard events under ``tensorboard/dqn``."""
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(str(Path(workdir) / TENSORBOARD_DIR / "dqn"), ["tensorboard"]))


def close_sb3_logger(model: Any) -> None:
    """Write what the chunk recorded since SB3's last dump (it dumps every few episodes only) with the mean
    episode return and length of its recent episodes, at the chunk's last transition; close the event file."""
    from stable_baselines3.common.utils import safe_mean

    episodes = list(model.ep_info_buffer or [])
    if episodes:
        model.logger.record("rollout/ep_rew_mean", safe_mean([ep["r"] for ep in episodes]))
        model.logger.record("rollout/ep_len_mean", safe_mean([ep["l"] for ep in episodes]))
    model.logger.dump(step=int(model.num_timesteps))
    model.logger.close()


def _scalars(values: dict[str, Any]) -> dict[str, float]:
    """The finite numbers of a result dict (bools and NaN left out)."""
    out = {}
    for key, v in values.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v)):
            out[key] = float(v)
    return out


def _write(workdir: str | Path, step: int, scalars: dict[str, float]) -> None:
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(log_dir=str(Path(workdir) / TENSORBOARD_DIR / "iters"))
    try:
        for tag, value in scalars.items():
            writer.add_scalar(tag, value, global_step=step)
    finally:
        writer.close()


def log_evaluation(workdir: str | Path, iteration: int, result: dict[str, Any]) -> None:
    """``eval/<key>`` for every number of :func:`iters.core.loop.evaluate`'s result (returns, task metrics)."""
    skip = {"iteration"}
    _write(workdir, iteration, {f"eval/{k}": v for k, v in _scalars(result).items()
                                if k not in skip and not k.endswith("seconds")})


def log_feedback(workdir: str | Path, iteration: int, result: dict[str, Any]) -> None:
    """What :func:`iters.core.loop.apply_feedback` learned: ``feedback/*`` (marks, B's size, matches) and
    ``rs/*`` (the refit's losses and epochs, R_s on marked, augmented and unmarked windows)."""
    rs_keys = {"train_loss", "val_loss", "epochs", "rows", "n", "n_train", "n_val"}
    scalars = {}
    for k, v in _scalars(result).items():
        if k in ("iteration", "fit_threads") or k.endswith("seconds"):
            continue
        if k.startswith("rs_"):
            scalars[f"rs/{k[3:]}"] = v
        elif k in rs_keys:
            scalars[f"rs/{k}"] = v
        else:
            scalars[f"feedback/{k}"] = v
    _write(workdir, iteration, scalars)
