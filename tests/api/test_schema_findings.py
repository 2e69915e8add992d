"""What schema fuzzing (schemathesis --checks all) found, each fixed: a method the schema does not list is a
405 naming the ones it does, a trajectory asked for in another run is as "not found" as a missing one, and the
schema says what the server checks (feature names, env kwargs, auto and simulated users, whole-number layer
sizes) while a valid body the run refuses (a feature or env that is not the run's) is a 409."""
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


def test_feature_names_in_the_schema_are_those_of_the_environments(world: World) -> None:
    """A feature explanation names features of the server's environments, in the schema too: "" or an unknown
    name is a schema violation (422), not a schema-valid body the server refuses."""
    import re

    from iters.api.catalog import RegistryCatalog

    items = world.client.get(f"{API}/openapi.json").json()["components"]["schemas"]["FeatureExplanation"][
        "properties"]["features"]["items"]
    names = {f for t in RegistryCatalog().list_tasks() for f in t.feature_names}
    assert names and all(re.fullmatch(items["pattern"], f) for f in names)
    assert not any(re.fullmatch(items["pattern"], bad) for bad in ("", "agent", "agent_x ", "nope", "\x00"))
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    traj = world.trajectories(run["id"])[0]["id"]
    path = f"{API}/runs/{run['id']}/iterations/1/marks"
    body = {"trajectory_id": traj, "start_step": 0, "end_step": 1}
    for bad in ([""], ["nope"]):
        r = world.client.post(path, json={**body, "explanation": {"kind": "feature", "features": bad}})
        assert r.status_code == 422 and r.json()["field"] == "explanation.features", (bad, r.text)
    ok = world.client.post(path, json={**body, "explanation": {"kind": "feature", "features": ["agent_x"]}})
    assert ok.status_code == 201, ok.text


def test_a_feature_of_another_environment_is_a_409_naming_the_runs_features(world: World) -> None:
    """"stock" is a feature (of inventory), so the schema takes it; a gridworld run does not: a conflict with
    the run, which the body cannot express."""
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    traj = world.trajectories(run["id"])[0]["id"]
    body = {"trajectory_id": traj, "start_step": 0, "end_step": 1,
            "explanation": {"kind": "feature", "features": ["agent_x", "stock"]}}
    for path in (f"{API}/runs/{run['id']}/iterations/1/marks", f"{API}/runs/{run['id']}/iterations/1/marks/preview"):
        r = world.client.post(path, json=body)
        assert r.status_code == 409 and r.json()["field"] == "explanation.features", r.text
        assert "'stock'" in r.json()["detail"] and "agent_x" in r.json()["detail"]


def test_a_validate_env_that_is_not_the_runs_is_a_409(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    traj = world.trajectories(run["id"])[0]["id"]
    rule = "COUNT(action > 0) > 0"
    for ref in ({"run_id": run["id"]}, {"trajectory_id": traj}):
        r = world.client.post(f"{API}/rules/validate", json={"rule": rule, "env": "inventory", **ref})
        assert r.status_code == 409 and r.json()["field"] == "env", (ref, r.text)
        assert "'gridworld'" in r.json()["detail"], r.text
        same = world.client.post(f"{API}/rules/validate", json={"rule": rule, "env": "gridworld", **ref})
        assert same.status_code == 200 and same.json()["valid"] is True, same.text
    assert "409" in world.client.get(f"{API}/openapi.json").json()["paths"][f"{API}/rules/validate"]["post"][
        "responses"]


def _per_env(run_create: dict, key: str) -> dict[str, dict]:
    """The if/then rules of RunCreate that narrow ``key`` for one environment, by environment."""
    return {rule["if"]["properties"]["env"]["const"]: rule["then"]["properties"][key]
            for rule in run_create.get("allOf", [])
            if "env" in rule.get("if", {}).get("properties", {}) and key in rule["then"]["properties"]}


def test_env_kwargs_in_the_schema_are_the_environments_own_with_their_bounds(world: World) -> None:
    from iters.core.envs.inventory import MAX_DEMAND_MEAN

    kwargs = _per_env(world.client.get(f"{API}/openapi.json").json()["components"]["schemas"]["RunCreate"],
                      "env_kwargs")
    assert kwargs["inventory"] == {"type": "object", "additionalProperties": False, "properties": {
        "demand_mean": {"type": "number", "minimum": 0, "maximum": MAX_DEMAND_MEAN}}}
    assert kwargs["gridworld"] == {"type": "object", "additionalProperties": False, "properties": {}}
    # the environment's own check says the same: the bounds are taken, one step beyond them is not
    for value, status in ((0, 201), (MAX_DEMAND_MEAN, 201), (-0.5, 422), (MAX_DEMAND_MEAN + 1, 422)):
        r = world.client.post(f"{API}/runs", json={"env": "inventory", "k": 100, "env_kwargs": {"demand_mean": value}})
        assert r.status_code == status, (value, r.text)
    r = world.client.post(f"{API}/runs", json={"env": "gridworld", "k": 100, "env_kwargs": {"size": 5}})
    assert r.status_code == 422 and r.json()["field"].startswith("env_kwargs"), r.text


def test_auto_in_the_schema_needs_a_user_and_a_named_user_needs_auto(world: World) -> None:
    run_create = world.client.get(f"{API}/openapi.json").json()["components"]["schemas"]["RunCreate"]
    assert _per_env(run_create, "auto") == {"cartpole": {"const": False}}  # the one env without a user
    named = [rule for rule in run_create["allOf"] if "simulated_user" in rule["if"].get("properties", {})]
    assert named == [{"if": {"properties": {"simulated_user": {"not": {"const": "default"}}},
                             "required": ["simulated_user"]},
                      "then": {"properties": {"auto": {"const": True}}, "required": ["auto"]}}]
    for body in ({"env": "cartpole", "auto": True}, {"env": "inventory", "simulated_user": "summary"}):
        r = world.client.post(f"{API}/runs", json={"k": 100, **body})
        assert r.status_code == 422, (body, r.text)
    ok = world.client.post(f"{API}/runs", json={"env": "inventory", "k": 100, "simulated_user": "summary", "auto": True})
    assert ok.status_code == 201, ok.text


def test_layer_sizes_sent_as_floats_without_fraction_are_integers(world: World) -> None:
    """JSON Schema's integer admits 256.0 in dqn.net_arch (the fuzzer sends it): taken as 256; 256.5 stays a 422."""
    body = {"env": "gridworld", "k": 100}
    r = world.client.post(f"{API}/runs", json={**body, "dqn": {"net_arch": [64.0, 32]}})
    assert r.status_code == 201 and r.json()["params"]["dqn"]["policy_kwargs"]["net_arch"] == [64, 32], r.text
    for bad in ([64.5], [True], ["64"]):
        r = world.client.post(f"{API}/runs", json={**body, "dqn": {"net_arch": bad}})
        assert r.status_code == 422 and r.json()["field"] == "dqn.net_arch", (bad, r.text)
