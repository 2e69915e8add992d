"""What schema fuzzing (schemathesis --checks all) found, each fixed: a method the schema does not list is a
405 naming the ones it does, and a trajectory asked for in another run is as "not found" as a missing one."""
from __future__ import annotations

from api_support import World

API = "/api/v1"


def test_undeclared_methods_on_marks_preview_are_405_with_allow(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    for method in ("PATCH", "DELETE", "PUT"):
        r = world.client.request(method, f"{API}/runs/{run['id']}/iterations/1/marks/preview", json={})
        assert r.status_code == 405, (method, r.text)
        assert r.headers["allow"] == "POST"
    # the mark routes themselves still take their ids
    assert world.client.delete(f"{API}/runs/{run['id']}/iterations/1/marks/99999").status_code == 404


def test_a_trajectory_validated_against_another_run_is_a_404(world: World) -> None:
    one, two = world.create_run(), world.create_run()
    world.worker_summary(one["id"], 1)
    traj = world.trajectories(one["id"])[0]["id"]
    body = {"rule": "COUNT(action > 0) > 0", "trajectory_id": traj}
    assert world.client.post(f"{API}/rules/validate", json={**body, "run_id": one["id"]}).status_code == 200
    other = world.client.post(f"{API}/rules/validate", json={**body, "run_id": two["id"]})
    missing = world.client.post(f"{API}/rules/validate", json={**body, "run_id": 2_147_483_646})
    assert other.status_code == missing.status_code == 404, (other.text, missing.text)
    # the same answer as for a run that does not exist: nothing says where the trajectory is
    assert other.json()["detail"].replace(f"run {two['id']}", "run N") == \
        missing.json()["detail"].replace("run 2147483646", "run N")


def test_an_integer_sent_as_a_float_without_fraction_is_that_integer(world: World) -> None:
    """JSON Schema's "integer" admits 3.0 (so do JavaScript clients): taken as 3; 3.5, "3" and true stay 422."""
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    traj = world.trajectories(run["id"])[0]["id"]
    path = f"{API}/runs/{run['id']}/iterations/1/marks"
    ok = world.client.post(path, json={"trajectory_id": float(traj), "start_step": 0.0, "end_step": 1.0,
                                       "explanation": {"kind": "action"}})
    assert ok.status_code == 201, ok.text
    assert (ok.json()["trajectory_id"], ok.json()["start_step"], ok.json()["end_step"]) == (traj, 0, 1)
    for bad in (0.5, "0", True):
        r = world.client.post(path, json={"trajectory_id": traj, "start_step": bad, "end_step": 1,
                                          "explanation": {"kind": "action"}})
        assert r.status_code == 422 and r.json()["field"] == "start_step", (bad, r.text)
    moved = world.client.patch(f"{path}/{ok.json()['id']}", json={"end_step": 2.0})
    assert moved.status_code == 200 and moved.json()["end_step"] == 2, moved.text
    assert world.client.post(f"{API}/rules/validate", json={"rule": "COUNT(action > 0) > 0",
                                                            "run_id": float(run["id"])}).status_code == 200


def test_dqn_overrides_are_typed_in_the_schema_as_the_server_checks_them(world: World) -> None:
    from iters.core.params import DQN_PARAMS

    dqn = world.client.get(f"{API}/openapi.json").json()["components"]["schemas"]["RunCreate"]["properties"]["dqn"]
    assert dqn["additionalProperties"] is False
    assert set(dqn["properties"]) == {*DQN_PARAMS, "net_arch", "policy_kwargs"}
    for key, (kind, low, high) in DQN_PARAMS.items():
        prop = dqn["properties"][key]
        assert (prop["type"], prop["minimum"], prop["maximum"]) == ("integer" if kind is int else "number", low, high)
    body = {"env": "gridworld", "k": 100}
    assert world.client.post(f"{API}/runs", json={**body, "dqn": {"batch_size": 64}}).status_code == 201
    for bad in ({"batch_size": 0}, {"nope": 1}, {"policy_kwargs": {}}):  # {} was a KeyError (500)
        r = world.client.post(f"{API}/runs", json={**body, "dqn": bad})
        assert r.status_code == 422 and r.json()["field"].startswith("dqn"), (bad, r.text)


def test_run_parameters_sent_as_floats_without_fraction_are_integers(world: World) -> None:
    r = world.client.post(f"{API}/runs", json={"env": "gridworld", "k": 100.0, "m": 2.0, "lmbda": 1.0})
    assert r.status_code == 201, r.text
    assert (r.json()["k"], r.json()["m"], r.json()["lmbda"]) == (100, 2, 1.0)
    for bad in (2.5, "2", True):
        r = world.client.post(f"{API}/runs", json={"env": "gridworld", "k": 100, "m": bad})
        assert r.status_code == 422 and r.json()["field"] == "m", (bad, r.text)
