"""The worker's settings reach the core RunConfig of every run it trains."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from iters_worker import config


@pytest.fixture
def settings(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("ITERS_B0_WINDOWS", "full")
    monkeypatch.setenv("ITERS_RULE_SCOPE", "window")
    monkeypatch.setenv("ITERS_RS_FIT", "incremental")
    monkeypatch.setenv("ITERS_RS_SCALE_INPUTS", "true")
    monkeypatch.setenv("ITERS_SUMMARY_EPISODES", "7")
    config.get_worker_settings.cache_clear()
    yield config.get_worker_settings()
    config.get_worker_settings.cache_clear()


def test_make_config_passes_the_r_s_and_b0_settings(settings, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from iters_worker.steps import LoopSteps

    run = SimpleNamespace(env="gridworld", env_kwargs={}, k=100, n=2, m=3, l=5, p=50, lmbda=0.1, seed=4, dqn={})
    cfg = LoopSteps().make_config(run, tmp_path)
    assert (cfg.b0_windows, cfg.rs_fit, cfg.rs_scale_inputs, cfg.summary_episodes) == ("full", "incremental", True, 7)
    assert (cfg.k, cfg.n, cfg.m, cfg.seed, cfg.workdir) == (100, 2, 3, 4, str(tmp_path))
    assert cfg.rule_scope == "window"


def test_rule_scope_unset_leaves_the_environment_default(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from iters_worker.steps import LoopSteps

    monkeypatch.delenv("ITERS_RULE_SCOPE", raising=False)
    config.get_worker_settings.cache_clear()
    try:
        run = SimpleNamespace(env="inventory", env_kwargs={}, k=100, n=2, m=3, l=7, p=50, lmbda=0.5, seed=0, dqn={})
        cfg = LoopSteps().make_config(run, tmp_path)
        assert cfg.rule_scope is None and cfg.resolved().rule_scope == "window"  # Inventory's default
        monkeypatch.setenv("ITERS_RULE_SCOPE", "padding")
        with pytest.raises(ValueError, match="rule_scope"):
            config.WorkerSettings()
    finally:
        config.get_worker_settings.cache_clear()


def test_an_unknown_b0_windows_value_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ITERS_B0_WINDOWS", "short")
    with pytest.raises(ValueError, match="b0_windows"):
        config.WorkerSettings()
