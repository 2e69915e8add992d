"""What a user sends is checked when it is sent, with the code the worker runs: a rule explanation
must hold on the marked steps of the stored trajectory, and env kwargs must build the environment."""
from __future__ import annotations

import numpy as np
import pytest
from api_support import World, inventory_summary

from iters.core.trajectory_record import trajectory_from_record
from iters.core.augment import MarkRejected, augment_mark
from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.explanations import RuleExplanation

API = "/api/v1"
# week 0-6: 3 orders; week 7-13: 6 orders (more than 5)
ACTIONS = [1, 0, 2, 0, 1, 0, 0, 1, 1, 3, 1, 2, 1, 0, 0]
RULE = "COUNT(action > 0) > 5"


def _inventory(world: World) -> tuple[int, dict]:
    run = world.create_run(env="inventory", k=100, n=3, m=1, l=7, p=10)
    inventory_summary(world, run["id"], [ACTIONS])
    return run["id"], world.trajectories(run["id"])[0]


def _mark(world: World, run_id: int, traj_id: int, start: int, end: int, explanation: dict):
    return world.client.post(f"{API}/runs/{run_id}/iterations/1/marks",
                             json={"trajectory_id": traj_id, "start_step": start, "end_step": end,
                                   "explanation": explanation})


def test_a_rule_that_does_not_hold_on_the_marked_steps_is_422_saying_what_to_fix(world: World) -> None:
    run_id, traj = _inventory(world)
    r = _mark(world, run_id, traj["id"], 0, 6, {"kind": "rule", "rule": RULE})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["field"] == "explanation.rule"
    detail = body["detail"]
    assert RULE in detail and "does not hold on steps 0–6" in detail, detail
    assert "COUNT(action > 0) = 3" in detail, detail  # what the steps have instead
    assert "Traceback" not in detail and "/" not in detail.replace("/rules/validate", "")
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 0
    # the week that does have more than 5 orders is accepted
    assert _mark(world, run_id, traj["id"], 7, 13, {"kind": "rule", "rule": RULE}).status_code == 201


def test_the_api_and_the_worker_agree_on_which_rule_marks_hold(world: World) -> None:
    """The worker's augmentation rejects exactly the marks the API answers 422 for."""
    run_id, traj = _inventory(world)
    task = get_task("inventory")
    t = trajectory_from_record(traj, task.feature_names)
    codec = WindowCodec(task, 7)
    rule = "COUNT(action > 0) >= 4"  # steps 0–6 and 1–7 have 3 orders
    for start in range(0, 9):
        end = start + 6
        r = _mark(world, run_id, traj["id"], start, end, {"kind": "rule", "rule": rule})
        try:
            augment_mark(t.states, t.actions, start, end, RuleExplanation(rule), codec, 4,
                         np.random.default_rng(0), rule_scope="window")
            worker_ok = True
        except MarkRejected:
            worker_ok = False
        assert (r.status_code == 201) == worker_ok, (start, r.text)


def test_editing_a_rule_mark_is_checked_on_the_new_steps_and_rule(world: World) -> None:
    run_id, traj = _inventory(world)
    mark = _mark(world, run_id, traj["id"], 7, 13, {"kind": "rule", "rule": RULE}).json()
    url = f"{API}/runs/{run_id}/iterations/1/marks/{mark['id']}"
    r = world.client.patch(url, json={"start_step": 0, "end_step": 6})
    assert r.status_code == 422 and "does not hold on steps 0–6" in r.json()["detail"], r.text
    r = world.client.patch(url, json={"explanation": {"kind": "rule", "rule": "COUNT(action > 0) > 6"}})
    assert r.status_code == 422 and "COUNT(action > 0) = 6" in r.json()["detail"], r.text
    # an action explanation on the same steps needs no rule to hold
    r = world.client.patch(url, json={"start_step": 0, "end_step": 6, "explanation": {"kind": "action"}})
    assert r.status_code == 200, r.text
    # nor does a feature mark turned back into a rule mark that holds
    r = world.client.patch(url, json={"start_step": 7, "end_step": 13,
                                      "explanation": {"kind": "rule", "rule": RULE}})
    assert r.status_code == 200, r.text


@pytest.mark.parametrize("kwargs, words", [
    ({"demand_mean": -5}, "demand_mean must be >= 0"),
    ({"demand_mean": 1e300}, "demand_mean"),
    ({"demand_mean": 1e19}, "demand_mean"),
])
def test_env_kwargs_the_environment_rejects_are_422_with_its_message(world: World, kwargs: dict,
                                                                     words: str) -> None:
    r = world.client.post(f"{API}/runs", json={"env": "inventory", "env_kwargs": kwargs, "k": 100})
    assert r.status_code == 422, r.text
    body = r.json()
    assert words in body["detail"] and body["field"] == "env_kwargs", body
    assert "Traceback" not in body["detail"]
    assert world.client.get(f"{API}/runs").json()["total"] == 0
    assert world.queue.calls == []


def test_env_kwargs_the_environment_accepts_start_a_run(world: World) -> None:
    r = world.client.post(f"{API}/runs", json={"env": "inventory", "env_kwargs": {"demand_mean": 30}, "k": 100})
    assert r.status_code == 201, r.text
    assert r.json()["env_kwargs"] == {"demand_mean": 30}


def test_inventory_env_rejects_absurd_demand() -> None:
    from iters.core.envs.inventory import InventoryEnv

    for bad in (1e300, float("inf"), float("nan"), 1e19):
        with pytest.raises(ValueError, match="demand_mean"):
            InventoryEnv(demand_mean=bad)
    env = InventoryEnv(demand_mean=1000.0)  # large but fine: every step still works
    env.reset(seed=0)
    env.step(1)


def test_a_rule_mark_is_checked_in_the_runs_own_rule_scope(world: World) -> None:
    """Inventory reads rules over whole windows by default; a run created with rule_scope "marked" reads
    them on the marked steps, and its marks are checked that way."""
    rule = "COUNT(action > 0) = 5 AND COUNT(action = 0) = 0"  # steps 8-12: five orders, no idle day
    answers = {}
    for scope in (None, "marked"):
        run = world.create_run(env="inventory", k=100, n=3, m=1, l=7, p=10, **({"rule_scope": scope} if scope else {}))
        inventory_summary(world, run["id"], [ACTIONS])
        traj = world.trajectories(run["id"])[0]
        answers[scope] = _mark(world, run["id"], traj["id"], 8, 12, {"kind": "rule", "rule": rule})
    assert answers[None].status_code == 422 and "whole windows" in answers[None].json()["detail"], answers[None].text
    assert answers["marked"].status_code == 201, answers["marked"].text
