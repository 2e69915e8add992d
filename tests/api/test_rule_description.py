"""``POST /rules/validate`` says in one sentence what a valid rule matches, with the env's action names and
the run's window length l."""
from __future__ import annotations

from api_support import World

API = "/api/v1"


def validate(world: World, **body: object) -> dict:
    r = world.client.post(f"{API}/rules/validate", json=body)
    assert r.status_code == 200, r.text
    return r.json()


def test_a_valid_rule_is_described_with_the_envs_actions_and_default_l(world: World) -> None:
    out = validate(world, env="inventory", rule="COUNT(action > 0) > 5")
    assert out["valid"] is True
    assert out["description"] == "In a window of up to 7 consecutive steps, the action is not buy_0 on more than 5 steps."
    out = validate(world, env="highway", rule="COUNT(action = lane_left OR action = lane_right) >= 3 AND MEAN(vx) < 0.2")
    assert out["description"] == ("In a window of up to 5 consecutive steps, the action is lane_left or lane_right "
                                  "on at least 3 steps, and the mean of vx is below 0.2.")


def test_the_sentence_uses_the_runs_l_also_for_a_trajectory(world: World) -> None:
    run = world.create_run(l=3)
    sentence = "In a window of up to 3 consecutive steps, the action is turn on more than 3 steps (never: a window has at most 3 steps)."
    assert validate(world, run_id=run["id"], rule="COUNT(action == turn) > 3")["description"] == sentence
    world.worker_summary(run["id"], 1, m=1, T=6)
    traj = world.trajectories(run["id"])[0]
    out = validate(world, trajectory_id=traj["id"], rule="COUNT(action == turn) > 3")
    assert out["description"] == sentence and out["matching_steps"] == []


def test_an_invalid_rule_has_no_description(world: World) -> None:
    out = validate(world, env="gridworld", rule="COUNT(action == jump) > 3")
    assert out["valid"] is False and out["description"] is None and "jump" in out["error"]
