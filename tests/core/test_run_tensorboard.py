"""A run's TensorBoard event files: SB3's DQN logs across chunks and ITERS' per-iteration scalars, read back
with TensorBoard's own reader."""
from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch")
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from iters.core import loop  # noqa: E402
from iters.core.explanations import ActionExplanation  # noqa: E402
from iters.core.spec import MarkSpec  # noqa: E402


def _scalars(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(logdir))
    acc.Reload()
    # by step: each iteration's scalars come from their own event file, read in file-name order
    return {tag: sorted((e.step, e.value) for e in acc.Scalars(tag)) for tag in acc.Tags()["scalars"]}


def test_a_run_writes_dqn_and_iteration_scalars(tmp_path: Path) -> None:
    cfg = loop.RunConfig(env="gridworld", workdir=str(tmp_path / "run"), k=150, n=2, p=50, l=4, eval_episodes=2,
                         summary_episodes=2, b0_episodes=2, rs_scale_inputs=True,
                         dqn={"policy_kwargs": {"net_arch": [16, 16]}, "learning_starts": 20, "buffer_size": 500})
    rows = loop.run_iters(cfg, lambda trajs, l: [MarkSpec(0, 0, 3, ActionExplanation())], progress=False)
    tb = tmp_path / "run" / "tensorboard"
    dqn = _scalars(tb / "dqn")
    assert {"train/loss", "rollout/exploration_rate", "rollout/ep_rew_mean", "rollout/ep_len_mean"} <= set(dqn)
    steps = [s for s, _ in dqn["train/loss"]]
    assert max(steps) > 150 and min(steps) <= 150  # both chunks, stepped by transitions

    it = _scalars(tb / "iters")
    for tag in ("eval/env_return", "eval/true_return", "eval/goal", "feedback/marks", "feedback/buffer_size",
                "rs/train_loss", "rs/val_loss", "rs/marked_mean"):
        assert [s for s, _ in it[tag]] == [1, 2], tag
    assert [v for _, v in it["eval/env_return"]] == pytest.approx([r["env_return"] for r in rows])
    assert [v for _, v in it["feedback/marks"]] == [1.0, 1.0]
    assert not any(k.endswith("seconds") for k in it)
