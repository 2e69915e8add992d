"""R_s: learns -M on a toy buffer, predicts batched, saves/loads atomically."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from iters.core import reward_model as rm  # noqa: E402
from iters.core.reward_model import RefitPlan, RewardModel, new_reward_model, refit_threads  # noqa: E402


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


def test_incremental_fit_learns_the_change_and_keeps_the_rest() -> None:
    """Iteration 2 marks a new pattern: an incremental refit learns it from the changed rows plus a
    rehearsal sample, per epoch touches far fewer rows than |B|, and keeps the old targets."""
    rng = np.random.default_rng(0)
    n_old, n_new, size = 12_000, 1_000, 16
    w = rng.integers(0, 2, size=(n_old + n_new, size)).astype(np.float32)
    w[:n_old, 5] = 0.0
    m = np.zeros(n_old + n_new, np.float32)
    m[:1500], w[:1500, :4] = 1.0, 1.0  # pattern A, marked in iteration 1
    w[1500:n_old, 0] = 0.0  # unmarked rows never show pattern A
    model = RewardModel(size, seed=0, epochs=10, batch_size=256)
    model.fit(ToyBuffer(w[:n_old], m[:n_old]))
    w[n_old:, 5], m[n_old:] = 2.0, 2.0  # pattern B (feature 5 == 2), marked twice in iteration 2
    res = model.fit_incremental(w, -m, np.arange(n_old, n_old + n_new),
                                RefitPlan(min_rehearsal=1000, max_epochs=10, patience=10, target_loss=0.0))
    assert res["n"] == n_old + n_new and res["n_per_epoch"] < (n_old + n_new) / 4
    pred = model.predict(w)
    assert abs(pred[n_old:].mean() + 2.0) < 0.25, pred[n_old:].mean()
    assert abs(pred[:1500].mean() + 1.0) < 0.25, pred[:1500].mean()
    assert abs(pred[1500:n_old].mean()) < 0.25, pred[1500:n_old].mean()


def test_first_fit_with_changed_is_incremental_and_full_fit_is_unchanged() -> None:
    """A fresh model given ``changed`` learns from those rows plus rehearsal (the unchanged rows teach it
    R_s = 0), training far fewer rows than the full fit, which stays the reference's."""
    buf = toy_buffer(n=6000)
    a, b = RewardModel(16, seed=2, epochs=3), RewardModel(16, seed=2, epochs=3)
    ra = a.fit(buf)
    assert ra["epochs"] == 3 and ra["rows_trained"] == 3 * (6000 - 1200) and "n_per_epoch" not in ra
    rb = b.fit(buf, changed=np.arange(100), plan=RefitPlan(min_rehearsal=500, max_epochs=3, patience=3))
    assert rb["n_per_epoch"] == 80 + 500 and rb["rows_trained"] <= 3 * 580


def test_incremental_refit_stops_early_and_keeps_its_best_epoch() -> None:
    """Patience on the validation loss: the refit stops before max_epochs once the loss stalls or reaches
    the target, and the weights it keeps are the best epoch's (the reported val_loss is that minimum)."""
    rng = np.random.default_rng(1)
    w = rng.random((8000, 8)).astype(np.float32)
    m = (w[:, 0] > 0.5).astype(np.float32)
    model = RewardModel(8, seed=0, lr=3e-3, optimizer="adam")
    res = model.fit_incremental(w, -m, np.flatnonzero(m), RefitPlan(max_epochs=50, patience=2, target_loss=0.02))
    assert res["epochs"] < 50
    assert res["val_loss"] == min(res["val_history"])
    assert res["val_loss"] <= 0.02 or res["val_history"][-1] > res["val_loss"]
    pred = model.predict(w)
    assert abs(pred[m == 1].mean() + 1) < 0.2 and abs(pred[m == 0].mean()) < 0.2
    assert model.optimizer.param_groups[0]["lr"] == 3e-3  # plateau decay does not carry into the next refit


def test_refit_is_the_same_with_one_or_two_threads() -> None:
    """The refit's thread count (refit_threads) changes its speed only: the weights are bitwise equal."""
    import torch

    rng = np.random.default_rng(2)
    w = rng.random((3000, 12)).astype(np.float32)
    m = (w[:, :2].sum(axis=1) > 1).astype(np.float32)
    before = torch.get_num_threads()
    preds = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            model = RewardModel(12, seed=3, lr=3e-3, optimizer="adam")
            model.fit_incremental(w, -m, np.arange(1500), RefitPlan(max_epochs=3, patience=3, target_loss=0.0))
            preds.append(model.predict(w))
    finally:
        torch.set_num_threads(before)
    np.testing.assert_array_equal(preds[0], preds[1])


def test_new_reward_model_by_refit_mode_and_refit_threads() -> None:
    assert new_reward_model(8, "full").optimizer_name == "rmsprop"
    inc = new_reward_model(8, "incremental", input_bounds=(np.zeros(8), np.ones(8)))
    assert inc.optimizer_name == "adam" and inc.scaled and inc.lr == 3e-3
    with pytest.raises(ValueError, match="rs_fit"):
        new_reward_model(8, "sometimes")
    assert refit_threads(3) == 3 and refit_threads(0) == 1
    assert 1 <= refit_threads() <= len(os.sched_getaffinity(0))
    idle = rm._idle_cpus(0.05)
    assert idle is None or 0.0 <= idle <= (os.cpu_count() or 1) + 1e-6


def test_refit_threads_follow_the_cpus_idle_right_before_the_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1, 2, 3})
    for idle, want in ((4.0, 4), (1.95, 2), (1.5, 1), (0.2, 1)):
        monkeypatch.setattr(rm, "_idle_cpus", lambda *_a, v=idle: v)
        assert refit_threads() == want, idle
    monkeypatch.setattr(rm, "_idle_cpus", lambda *_a: None)  # no /proc/stat: the load average decides
    monkeypatch.setattr(os, "getloadavg", lambda: (3.0, 3.0, 3.0))
    assert refit_threads() == 1


def test_input_scaling_fast_forward_and_save_load(tmp_path) -> None:
    """A scaled model: the numpy fast forward (scaling folded into layer 1) equals predict, and save/load
    keeps the bounds; bounds of the wrong shape are refused."""
    low, high = np.zeros(6, np.float32), np.array([50, 50, 4, 4, 1, 7], np.float32)
    model = RewardModel(6, seed=1, epochs=2, input_bounds=(low, high))
    x = (np.random.default_rng(0).random((300, 6)) * high).astype(np.float32)
    model.fit_arrays(x, -(x[:, 0] > 25).astype(np.float32))
    np.testing.assert_allclose(model.fast_forward(300)(x), model.predict(x), rtol=1e-4, atol=1e-5)
    model.save(tmp_path / "rs.pt")
    again = RewardModel.load(tmp_path / "rs.pt")
    assert again.scaled
    np.testing.assert_allclose(again.predict(x), model.predict(x), rtol=1e-6)
    with pytest.raises(ValueError, match="input_bounds"):
        RewardModel(6, input_bounds=(low[:3], high[:3]))


def test_input_scaling_fits_a_threshold_on_raw_scale_inputs_better() -> None:
    """Stock-like inputs (0–50) beside small ones: the [0, 1]-scaled model fits a count threshold far
    better than the raw one with the same budget (the reason the option exists)."""
    rng = np.random.default_rng(0)
    n, l = 6000, 7
    stock = rng.integers(0, 51, size=(n, l + 1)).astype(np.float32)
    acts = rng.integers(0, 5, size=(n, l)).astype(np.float32)
    x = np.concatenate([stock, acts, np.full((n, 1), l, np.float32)], axis=1)
    y = -((acts > 0).sum(1) > 5).astype(np.float32)
    low = np.zeros(x.shape[1], np.float32)
    high = np.concatenate([np.full(l + 1, 50), np.full(l, 4), [l]]).astype(np.float32)
    raw = RewardModel(x.shape[1], seed=0, epochs=8)
    scaled = RewardModel(x.shape[1], seed=0, epochs=8, input_bounds=(low, high))
    r, s = raw.fit_arrays(x, y), scaled.fit_arrays(x, y)
    assert s["val_loss"] < 0.7 * r["val_loss"], (s, r)  # measured 0.13 vs 0.25 (= the variance of y)


def test_a_training_process_flushes_denormal_floats_to_zero() -> None:
    """Adam's moments of idle weights decay into the denormal range, where the CPU is several times slower
    (bench/denormals.py): every process that trains configures itself to flush them to zero."""
    import subprocess
    import sys

    code = ("import torch; from iters.core.reward_model import configure_torch_threads\n"
            "tiny = torch.tensor([1e-39], dtype=torch.float32)\n"
            "before = float(tiny * 1.0)\n"
            "configure_torch_threads(1)\n"
            "print(before > 0, float(torch.tensor([1e-39], dtype=torch.float32) * 1.0) == 0.0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["True", "True"]
