"""RunParams: one definition of a run's parameters, resolved in one place, read by every adapter."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from iters.core.envs.registry import get_task
from iters.core.params import GLOBAL_DEFAULTS, ParamError, RunParams, describe_params, resolve_params


def test_none_takes_the_environments_default_then_the_global_one() -> None:
    inv, grid = get_task("inventory"), get_task("gridworld")
    assert resolve_params(RunParams(env="inventory"), inv).rule_scope == "window"  # Inventory's defaults
    assert resolve_params(RunParams(env="gridworld"), grid).rule_scope == GLOBAL_DEFAULTS["rule_scope"]
    assert resolve_params(RunParams(env="gridworld", rule_scope="window"), grid).rule_scope == "window"
    r = resolve_params(RunParams(env="gridworld", rs_fit="full"), grid)
    assert r.rs_scale_inputs is False  # derived from rs_fit where the environment says nothing
    assert resolve_params(RunParams(env="inventory"), inv).rs_scale_inputs is True
    assert resolve_params(RunParams(env="gridworld"), grid).rs_scale_inputs is False  # GridWorld's own default
    assert r.dqn["gamma"] == 0.98 and resolve_params(r, grid) == r  # resolving twice changes nothing


def test_a_value_the_run_cannot_use_names_its_field() -> None:
    grid = get_task("gridworld")
    for params, field in ((RunParams(env="gridworld", dqn={"gama": 0.9}), "dqn.gama"),
                          (RunParams(env="gridworld", env_kwargs={"size": 3}), "env_kwargs.size"),
                          (RunParams(env="gridworld", simulated_user="summary"), "simulated_user")):
        with pytest.raises(ParamError) as exc:
            resolve_params(params, grid)
        assert exc.value.field == field and str(exc.value)
    with pytest.raises(ValueError, match="b0_windows"):
        RunParams(env="gridworld", b0_windows="short")
    with pytest.raises(ValueError, match="Extra inputs"):
        RunParams(env="gridworld", b0_window="full")


def test_the_api_reads_run_params_without_torch() -> None:
    code = "import sys; import iters.core.params, iters.api.schemas; print('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "False"


# ---- a knob added by its definition in RunParams and the line of the loop that reads it: rs_max_epochs
def test_rs_max_epochs_reaches_the_refit_through_run_params(tmp_path: Path) -> None:
    from iters.core import loop
    from iters.core.explanations import ActionExplanation
    from iters.core.spec import Trajectory

    t = Trajectory(states=np.zeros((9, 5), np.float32), actions=np.ones(8, np.int64), env_rewards=np.zeros(8),
                   true_rewards=np.zeros(8), train_rewards=np.zeros(8))
    epochs = {}
    for cap in (1, 20):
        cfg = loop.RunConfig(env="gridworld", workdir=str(tmp_path / f"e{cap}"), p=200, b0_episodes=3,
                             rs_max_epochs=cap)
        loop.init_run(cfg)
        epochs[cap] = loop.apply_feedback(cfg, 1, [(t, 0, 3, ActionExplanation())])["epochs"]
    assert epochs[1] == 1 < epochs[20]
    assert json.loads((tmp_path / "e1" / "config.json").read_text())["rs_max_epochs"] == 1


def test_rs_max_epochs_is_described_and_is_an_iters_reproduce_flag() -> None:
    from iters.core import reproduce

    described = {p["name"]: p for p in describe_params(get_task("gridworld"))}["rs_max_epochs"]
    assert (described["kind"], described["minimum"], described["default"]) == ("integer", 1, 20)
    parser = argparse.ArgumentParser()
    reproduce.register(parser.add_subparsers())
    base = ["reproduce", "--env", "gridworld", "--seeds", "0", "--no-baselines", "--workdir", "/r"]
    plain = reproduce.plan(parser.parse_args(base))[0][0]["cfg"]
    capped = reproduce.plan(parser.parse_args([*base, "--rs-max-epochs", "3"]))[0][0]["cfg"]
    assert plain["rs_max_epochs"] == 20 and capped["rs_max_epochs"] == 3
    assert capped["workdir"] == plain["workdir"] + "-rs_max_epochs3"


# ---- rs_rehearsal: added the same way (its field in RunParams, the one argument in loop.apply_feedback)
def test_rs_rehearsal_reaches_the_refit_plan_through_run_params(tmp_path: Path, monkeypatch) -> None:
    from iters.core import loop
    from iters.core.explanations import ActionExplanation
    from iters.core.reward_model import RewardModel
    from iters.core.spec import Trajectory

    plans = []
    fit = RewardModel.fit

    def spy(self, buf, changed=None, plan=None, on_epoch=None):
        plans.append(plan)
        return fit(self, buf, changed=changed, plan=plan, on_epoch=on_epoch)

    monkeypatch.setattr(RewardModel, "fit", spy)
    t = Trajectory(states=np.zeros((9, 5), np.float32), actions=np.ones(8, np.int64), env_rewards=np.zeros(8),
                   true_rewards=np.zeros(8), train_rewards=np.zeros(8))
    cfg = loop.RunConfig(env="gridworld", workdir=str(tmp_path / "r"), p=200, b0_episodes=3, rs_rehearsal=2.5)
    loop.init_run(cfg)
    loop.apply_feedback(cfg, 1, [(t, 0, 3, ActionExplanation())])
    assert [p.rehearsal for p in plans] == [2.5]
    assert json.loads((tmp_path / "r" / "config.json").read_text())["rs_rehearsal"] == 2.5
    parser = argparse.ArgumentParser()
    from iters.core import reproduce

    reproduce.register(parser.add_subparsers())
    args = parser.parse_args(["reproduce", "--env", "gridworld", "--seeds", "0", "--no-baselines", "--workdir", "/r",
                              "--rs-rehearsal", "0.5"])
    assert reproduce.plan(args)[0][0]["cfg"]["rs_rehearsal"] == 0.5
    described = {p["name"]: p for p in describe_params(get_task("inventory"))}["rs_rehearsal"]
    assert (described["kind"], described["minimum"], described["maximum"], described["default"]) == (
        "number", 0, 100, 1.0)


def test_resolving_a_resolved_run_changes_nothing_in_any_environment() -> None:
    """The worker resolves the stored (already resolved) parameters again: the same values come back."""
    from iters.core.envs.registry import list_tasks

    for task in list_tasks():
        once = resolve_params(RunParams(env=task.name), task)
        assert resolve_params(once, task) == once, task.name
