"""A run trains with its own stored parameters: the worker's environment decides where files go and how
many threads it uses, never what the run learns."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from iters_worker import config

# what used to be worker settings (ITERS_B0_WINDOWS and the like), set two ways
ENV_A = {"ITERS_B0_WINDOWS": "full", "ITERS_RULE_SCOPE": "window", "ITERS_RS_FIT": "incremental",
         "ITERS_RS_SCALE_INPUTS": "true", "ITERS_SUMMARY_EPISODES": "7", "ITERS_EVAL_EPISODES": "3",
         "ITERS_B0_EPISODES": "2", "ITERS_TORCH_THREADS": "1"}
ENV_B = {"ITERS_B0_WINDOWS": "all", "ITERS_RULE_SCOPE": "marked", "ITERS_RS_FIT": "full",
         "ITERS_RS_SCALE_INPUTS": "false", "ITERS_SUMMARY_EPISODES": "70", "ITERS_EVAL_EPISODES": "30",
         "ITERS_B0_EPISODES": "20", "ITERS_TORCH_THREADS": "2"}


def _run(**params) -> SimpleNamespace:
    base = dict(env="gridworld", env_kwargs={}, k=100, n=2, m=3, l=5, p=50, lmbda=0.1, seed=4, dqn={},
                simulated_user="default")
    return SimpleNamespace(**base, params={**base, **params})


def _config(monkeypatch: pytest.MonkeyPatch, env: dict[str, str], run: SimpleNamespace, workdir: Path):
    from iters_worker.steps import LoopSteps

    for key, value in env.items():
        monkeypatch.setenv(key, value)
    config.get_worker_settings.cache_clear()
    try:
        return LoopSteps().make_config(run, workdir)
    finally:
        config.get_worker_settings.cache_clear()


def test_two_worker_environments_train_a_run_identically(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    run = _run(b0_windows="all", rule_scope="window", rs_fit="full", eval_episodes=9, summary_episodes=8,
               b0_episodes=6, rs_max_epochs=4)
    a = _config(monkeypatch, ENV_A, run, tmp_path)
    b = _config(monkeypatch, ENV_B, run, tmp_path)
    assert a.resolved().params() == b.resolved().params()  # every parameter, resolved
    assert (a.b0_windows, a.rule_scope, a.rs_fit, a.eval_episodes, a.summary_episodes, a.b0_episodes) == \
        ("all", "window", "full", 9, 8, 6)  # the run's, not either environment's
    assert (a.k, a.n, a.m, a.seed, a.workdir, a.rs_max_epochs) == (100, 2, 3, 4, str(tmp_path), 4)
    assert (a.threads, b.threads) == (1, 2)  # infrastructure stays the worker's


def test_parameters_the_run_leaves_out_take_the_environment_default(monkeypatch: pytest.MonkeyPatch,
                                                                       tmp_path: Path) -> None:
    pytest.importorskip("torch")
    run = SimpleNamespace(env="inventory", env_kwargs={}, k=100, n=2, m=3, l=7, p=50, lmbda=0.5, seed=0, dqn={},
                          simulated_user="default", params={})
    cfg = _config(monkeypatch, ENV_A, run, tmp_path)
    c = cfg.resolved()
    assert (cfg.k, cfg.l, cfg.lmbda) == (100, 7, 0.5)  # from the columns when params has none
    assert (c.rule_scope, c.b0_windows, c.b0_episodes, c.rs_fit, c.eval_episodes) == \
        ("window", "all", 2000, "incremental", 100)  # Inventory's and the global defaults, not ENV_A's


def test_the_worker_settings_hold_no_run_parameter() -> None:
    from iters.core.params import RunParams

    assert not set(RunParams.model_fields) & set(config.WorkerSettings.model_fields)
