"""Environment plug-ins: task_from_gym with the user's features, the loader's checks and its error messages,
the installed example package (examples/iters-mountaincar) found through its entry point."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from iters.core.envs.generic import task_from_gym
from iters.core.envs.plugins import PluginError, PluginSource, configured_sources, load_sources
from iters.core.spec import FeatureSpec, Trajectory

BUILT_INS = ["gridworld", "inventory", "highway", "cartpole"]


def _module(tmp_path: Path, name: str, body: str) -> None:
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(body))


def _src(target: str) -> PluginSource:
    return PluginSource("ITERS_TASK_PLUGINS", target)


def test_task_from_gym_takes_feature_names_and_bounds_from_the_user() -> None:
    t = task_from_gym("mc", "MountainCar-v0", features=(("position", -1.2, 0.6), FeatureSpec("velocity", -0.07, 0.07,
                                                                                              "continuous")),
                      action_names=("left", "none", "right"))
    assert t.feature_names == ("position", "velocity") and t.features[0].kind == "continuous"
    assert t.lows.tolist() == pytest.approx([-1.2, -0.07]) and t.renderer == "table"
    env = t.make_env()
    obs, info = env.reset(seed=0)
    _, _, _, _, info = env.step(2)
    assert set(info["frame"]["features"]) == {"position", "velocity"}
    with pytest.raises(ValueError, match="2 components but 1 features"):
        task_from_gym("mc", "MountainCar-v0", features=(("position", -1.2, 0.6),))


def test_a_good_plug_in_module_loads(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(tmp_path))
    _module(tmp_path, "good_plugin", """
        from iters.core.envs.generic import task_from_gym
        def tasks():
            return [task_from_gym("acro", "Acrobot-v1"), task_from_gym("cart2", "CartPole-v1")]
        one = task_from_gym("cart3", "CartPole-v1")
    """)
    specs = load_sources([_src("good_plugin:tasks"), _src("good_plugin:one")], taken=BUILT_INS)
    assert [s.name for s in specs] == ["acro", "cart2", "cart3"]


@pytest.mark.parametrize("target, body, message", [
    ("missing_mod:task", None, "importing 'missing_mod' failed: ModuleNotFoundError"),
    ("broken_plugin:task", "import no_such_dependency\n", "importing 'broken_plugin' failed: ModuleNotFoundError"),
    ("attr_plugin:nope", "x = 1\n", "module 'attr_plugin' has no 'nope'"),
    ("no_colon_plugin", "x = 1\n", "write it as module:factory"),
    ("raising_plugin:task", "def task():\n    raise RuntimeError('gym id not found')\n",
     "the factory raised RuntimeError: gym id not found"),
    ("type_plugin:task", "def task():\n    return {'name': 'x'}\n", "expected a TaskSpec or a non-empty list of TaskSpecs"),
    ("list_plugin:task", "def task():\n    return [1, 2]\n", "got int"),
    ("empty_plugin:task", "def task():\n    return []\n", "expected a TaskSpec"),
    ("dup_builtin_plugin:task", "from iters.core.envs.generic import task_from_gym\n"
     "def task():\n    return task_from_gym('gridworld', 'CartPole-v1')\n",
     "task name 'gridworld' is already taken by a built-in task"),
    ("inf_plugin:task", "from iters.core.envs.generic import task_from_gym\n"
     "def task():\n    return task_from_gym('mc', 'MountainCar-v0', features=(('p', -1, float('inf')), ('v', -1, 1)))\n",
     "feature 'p': bounds must be finite"),
    ("badname_plugin:task", "from iters.core.envs.generic import task_from_gym\n"
     "def task():\n    return task_from_gym('My Env', 'CartPole-v1')\n", "the name must be"),
    ("field_plugin:task", "from iters.core.envs.generic import task_from_gym\n"
     "def task():\n    return task_from_gym('mc', 'MountainCar-v0', features=(('car position', -1, 1), ('v', -1, 1)))\n",
     "must be an identifier"),
])
def test_a_bad_plug_in_says_which_and_what_to_fix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, target: str,
                                                   body: str | None, message: str) -> None:
    monkeypatch.syspath_prepend(str(tmp_path))
    if body is not None:
        _module(tmp_path, target.split(":")[0], body)
    with pytest.raises(PluginError) as err:
        load_sources([_src(target)], taken=BUILT_INS)
    assert message in str(err.value) and f"ITERS_TASK_PLUGINS {target!r}" in str(err.value)


def test_two_plug_ins_with_one_name_are_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(tmp_path))
    _module(tmp_path, "twin_a", "from iters.core.envs.generic import task_from_gym\n"
                                "def task():\n    return task_from_gym('twin', 'CartPole-v1')\n")
    _module(tmp_path, "twin_b", "from iters_mountaincar import task as _mc\n"
                                "from dataclasses import replace\n"
                                "def task():\n    return replace(_mc(), name='twin')\n")
    with pytest.raises(PluginError, match="'twin' is already taken by plug-in ITERS_TASK_PLUGINS 'twin_a:task'"):
        load_sources([_src("twin_a:task"), _src("twin_b:task")], taken=BUILT_INS)


def test_the_example_package_is_found_through_its_entry_point() -> None:
    sources = configured_sources("")
    assert any(s.target == "iters_mountaincar:task" and "entry point 'mountaincar'" in s.origin for s in sources)
    assert [s.target for s in configured_sources(" a:b , c:d ", include_entry_points=False)] == ["a:b", "c:d"]
    (mc,) = load_sources([s for s in sources if s.target == "iters_mountaincar:task"], taken=BUILT_INS)
    assert mc.feature_names == ("position", "velocity") and mc.actions == ("push_left", "no_push", "push_right")


def test_the_mountaincar_user_marks_rocking_back_and_forth() -> None:
    from iters_mountaincar import metrics, rocking_user

    def traj(actions: list[int]) -> Trajectory:
        T = len(actions)
        return Trajectory(states=np.zeros((T + 1, 2), np.float32), actions=np.asarray(actions), env_rewards=-np.ones(T),
                          true_rewards=np.full(T, np.nan), train_rewards=-np.ones(T))

    steady, rocking = traj([2, 2, 2, 0, 0, 0, 1, 2]), traj([2, 2, 0, 2, 0, 2, 2, 1])
    marks = rocking_user([steady, rocking], l=4)
    assert [(m.trajectory, m.start_step, m.end_step, type(m.explanation).__name__) for m in marks] == \
        [(1, 1, 4, "ActionExplanation")]
    assert metrics(rocking)["rocking"] == pytest.approx(4 / 7) and metrics(steady)["rocking"] == pytest.approx(1 / 7)


BAD_ENV = {"ITERS_TASK_PLUGINS": "json:dumps"}
BAD_MESSAGE = "plug-in ITERS_TASK_PLUGINS 'json:dumps': the factory raised TypeError"


def test_the_api_and_the_cli_refuse_to_start_with_a_bad_plug_in(tmp_path: Path) -> None:
    import os

    env = {**os.environ, **BAD_ENV}
    api = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
        from iters.api.app import create_app
        from iters.settings import Settings
        create_app(Settings(database_url="sqlite:///{tmp_path / 'x.db'}"))
    """)], env=env, capture_output=True, text=True, timeout=120)
    assert api.returncode != 0 and BAD_MESSAGE in api.stderr
    cli = subprocess.run([str(Path(sys.executable).parent / "iters"), "migrate"], env=env, capture_output=True,
                         text=True, timeout=120)
    assert cli.returncode == 2 and cli.stderr.startswith(f"iters: {BAD_MESSAGE}")
