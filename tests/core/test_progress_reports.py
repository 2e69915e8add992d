"""The core's steps tell how far they are: episodes unrolled, R_s's epochs (what a wait shows)."""
from __future__ import annotations

import numpy as np

from iters.core.envs.registry import get_task
from iters.core.reward_model import RefitPlan, RewardModel
from iters.core.summary import random_act, unroll


def test_unroll_reports_each_finished_episode():
    task = get_task("gridworld")
    seen: list[tuple[int, int]] = []
    trajs = unroll(task, None, random_act(task.n_actions, 0), 5, 0, n_envs=2, record_frames=False,
                   progress=lambda done, total: seen.append((done, total)))
    assert len(trajs) == 5 and seen == [(i, 5) for i in range(1, 6)]


def test_fit_reports_each_epoch_of_at_most_max_epochs():
    rng = np.random.default_rng(0)
    w = rng.random((4000, 8)).astype(np.float32)
    m = (w[:, 0] > 0.5).astype(np.float32)
    seen: list[tuple[int, int]] = []
    model = RewardModel(8, seed=0, lr=3e-3, optimizer="adam")
    res = model.fit_incremental(w, -m, np.flatnonzero(m), RefitPlan(max_epochs=6), on_epoch=lambda d, t: seen.append((d, t)))
    assert seen == [(i, 6) for i in range(1, res["epochs"] + 1)]
    full: list[tuple[int, int]] = []
    RewardModel(8, seed=0, epochs=3).fit_arrays(w, -m, on_epoch=lambda d, t: full.append((d, t)))
    assert full == [(1, 3), (2, 3), (3, 3)]
