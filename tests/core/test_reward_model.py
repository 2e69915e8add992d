"""R_s: learns -M on a toy buffer, predicts batched, saves/loads atomically."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from iters.core.reward_model import RewardModel  # noqa: E402


@dataclass
class ToyBuffer:
    windows: np.ndarray
    counts: np.ndarray


def toy_buffer(n: int = 6000, size: int = 16, seed: int = 0) -> ToyBuffer:
    """Like B after two iterations: random windows (M=0), a pattern marked once (M=1) and one marked twice."""
    rng = np.random.default_rng(seed)
    w = rng.integers(0, 2, size=(n, size)).astype(np.float32)
    k = n // 3
    w[:k, :4] = 1.0  # pattern A: marked in iteration 1
    w[k:2 * k, :4] = 1.0
    w[k:2 * k, 4] = 3.0  # pattern A with feature 4 == 3: marked again in iteration 2
    w[2 * k:, 4] = np.where(w[2 * k:, 4] == 1, 2.0, 0.0)  # unmarked: feature 4 never 3
    m = np.zeros(n, np.float32)
    m[:k], m[k:2 * k] = 1.0, 2.0
    m[2 * k:][np.all(w[2 * k:, :4] == 1, axis=1)] = 1.0  # random windows that happen to show pattern A
    return ToyBuffer(w, m)


def test_fit_learns_minus_m() -> None:
    buf = toy_buffer()
    model = RewardModel(16, seed=0)
    before = model.predict(buf.windows)
    res = model.fit(buf)
    assert res["n"] == 6000 and res["val_loss"] < 0.1 and res["train_loss"] < 0.1
    pred = model.predict(buf.windows)
    for m in (0.0, 1.0, 2.0):
        sel = buf.counts == m
        assert abs(pred[sel].mean() + m) < 0.25, (m, pred[sel].mean())
    assert not np.allclose(before, pred)


def test_predict_shape_and_save_load(tmp_path) -> None:
    model = RewardModel(10, seed=3)
    x = np.random.default_rng(1).random((7, 10), dtype=np.float32)
    y = model.predict(x)
    assert y.shape == (7,) and y.dtype == np.float32
    model.save(tmp_path / "rs.pt")
    assert not list(tmp_path.glob("*.tmp"))
    again = RewardModel.load(tmp_path / "rs.pt")
    np.testing.assert_allclose(again.predict(x), y, rtol=1e-6)
    with pytest.raises(ValueError):
        model.fit_arrays(np.zeros((5, 3), np.float32), np.zeros(5, np.float32))


def test_same_seed_same_init() -> None:
    x = np.ones((2, 8), np.float32)
    np.testing.assert_array_equal(RewardModel(8, seed=5).predict(x), RewardModel(8, seed=5).predict(x))
