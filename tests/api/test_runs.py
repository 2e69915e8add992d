"""Runs: creation validated against the environment, pagination, stop, enqueue failures."""
from __future__ import annotations

from api_support import World

from iters.queue import START_RUN
from iters.store.models import Run

API = "/api/v1"


def test_create_run_uses_env_defaults_and_enqueues_start(world: World) -> None:
    r = world.client.post(f"{API}/runs", json={"env": "inventory", "seed": 3, "dqn": {"learning_rate": 1e-3}})
    assert r.status_code == 201, r.text
    run = r.json()
    assert (run["k"], run["n"], run["m"], run["l"], run["lmbda"]) == (10000, 30, 10, 7, 0.5)
    assert run["env_kwargs"]["demand_mean"] == 10.0
    assert run["dqn"]["learning_rate"] == 1e-3 and run["dqn"]["gamma"] == 0.8
    assert run["status"] == "queued" and run["seed"] == 3
    assert world.queue.named(START_RUN) == [{"run_id": run["id"]}]
    assert world.client.get(f"{API}/runs/{run['id']}").json()["id"] == run["id"]


def test_bad_params_are_422_with_a_message_and_nothing_enqueued(world: World) -> None:
    cases = [
        ({"env": "gridworld", "k": 0}, "k"),
        ({"env": "gridworld", "l": 0}, "l"),
        ({"env": "gridworld", "p": 0}, "p"),
        ({"env": "gridworld", "m": 0}, "m"),
        ({"env": "gridworld", "lmbda": -0.1}, "lmbda"),
        ({"env": "nosuchenv"}, "env"),
        ({"env": "gridworld", "dqn": {"learnin_rate": 0.1}}, "dqn.learnin_rate"),
        ({"env": "gridworld", "dqn": {"gamma": 2}}, "dqn.gamma"),
        ({"env": "gridworld", "dqn": {"net_arch": [0]}}, "dqn.net_arch"),
        ({"env": "inventory", "env_kwargs": {"demand": 3}}, "env_kwargs.demand"),
        ({"env": "inventory", "env_kwargs": {"demand_mean": "many"}}, "env_kwargs.demand_mean"),
        ({"env": "cartpole", "auto": True}, "auto"),
        ({"env": "inventory", "auto": True, "simulated_user": "strict"}, "simulated_user"),
        ({"env": "inventory", "simulated_user": "summary"}, "simulated_user"),  # only for auto runs
        ({"env": "gridworld", "auto": True, "simulated_user": "summary"}, "simulated_user"),
        ({"env": "gridworld", "lamda": 0.1}, "lamda"),
        ({"env": "gridworld", "name": "a\x00b"}, "name"),
    ]
    for body, field in cases:
        r = world.client.post(f"{API}/runs", json=body)
        assert r.status_code == 422, (body, r.text)
        err = r.json()
        assert err["field"] == field, (body, err)
        assert err["detail"] and isinstance(err["detail"], str)
    assert "gridworld" in world.client.post(f"{API}/runs", json={"env": "nosuchenv"}).json()["detail"]
    assert world.queue.calls == []
    assert world.client.get(f"{API}/runs").json()["total"] == 0


def test_auto_run_names_its_simulated_user(world: World) -> None:
    envs = {e["name"]: e for e in world.client.get(f"{API}/envs").json()}
    assert [u["name"] for u in envs["inventory"]["simulated_users"]] == ["default", "summary"]
    assert "best-ranked" in envs["inventory"]["simulated_users"][0]["description"]
    assert [u["name"] for u in envs["gridworld"]["simulated_users"]] == ["default"]
    assert envs["cartpole"]["simulated_users"] == []
    bad = world.client.post(f"{API}/runs", json={"env": "inventory", "auto": True, "simulated_user": "strict"})
    assert "choices: default, summary" in bad.json()["detail"]
    r = world.client.post(f"{API}/runs", json={"env": "inventory", "auto": True, "simulated_user": "summary"})
    assert r.status_code == 201, r.text
    assert r.json()["simulated_user"] == "summary"
    assert world.client.get(f"{API}/runs/{r.json()['id']}").json()["simulated_user"] == "summary"
    plain = world.client.post(f"{API}/runs", json={"env": "inventory"}).json()
    assert plain["simulated_user"] == "default"


def test_pagination_and_status_filter(world: World) -> None:
    ids = [world.create_run(name=f"r{i}")["id"] for i in range(5)]
    page = world.client.get(f"{API}/runs", params={"limit": 2, "offset": 0}).json()
    assert page["total"] == 5 and [r["id"] for r in page["items"]] == ids[::-1][:2]
    page3 = world.client.get(f"{API}/runs", params={"limit": 2, "offset": 4}).json()
    assert [r["id"] for r in page3["items"]] == [ids[0]]
    world.client.post(f"{API}/runs/{ids[1]}/stop")
    stopped = world.client.get(f"{API}/runs", params={"status": "stopped"}).json()
    assert stopped["total"] == 1 and stopped["items"][0]["id"] == ids[1]
    assert world.client.get(f"{API}/runs", params={"limit": 0}).status_code == 422
    assert world.client.get(f"{API}/runs", params={"limit": 201}).status_code == 422


def test_stop_is_idempotent_and_final(world: World) -> None:
    run = world.create_run()
    for _ in range(2):
        r = world.client.post(f"{API}/runs/{run['id']}/stop")
        assert r.status_code == 200 and r.json()["status"] == "stopped"
    # a worker finishing later does not resurrect a stopped run
    from iters.store import runs as runs_repo

    with world.sessions() as s:
        assert runs_repo.set_run_status(s, run["id"], "running") is False
        assert s.get(Run, run["id"]).status == "stopped"


def test_unknown_run_is_404(world: World) -> None:
    for method, path in [("get", "/runs/999"), ("post", "/runs/999/stop"), ("get", "/runs/999/iterations"),
                         ("get", "/runs/999/iterations/1"), ("get", "/runs/999/export"),
                         ("get", "/runs/999/iterations/1/trajectories"), ("post", "/runs/999/iterations/1/submit")]:
        r = getattr(world.client, method)(API + path)
        assert r.status_code == 404, (path, r.text)
        assert r.json()["code"] == "not_found"
    run = world.create_run()
    assert world.client.get(f"{API}/runs/{run['id']}/iterations/1").status_code == 404
    assert world.client.get(f"{API}/runs/0").status_code == 422


def test_queue_down_keeps_the_run_and_answers_503(world: World) -> None:
    world.queue.fail = True
    r = world.client.post(f"{API}/runs", json={"env": "gridworld"})
    assert r.status_code == 503 and "queue" in r.json()["detail"]
    with world.sessions() as s:
        runs = s.query(Run).all()
        assert len(runs) == 1 and runs[0].status == "failed" and "task queue" in (runs[0].error or "")
        assert "broker unreachable (test)" not in runs[0].error  # the broker's own error (its address) is logged only


def test_every_run_parameter_is_set_by_post_runs_stored_and_returned_resolved(world: World) -> None:
    body = {"env": "gridworld", "k": 100, "b0_windows": "all", "rule_scope": "window", "rs_fit": "full",
            "rs_scale_inputs": True, "b0_episodes": 7, "b0_policy": "m_env", "eval_episodes": 3,
            "summary_episodes": 4, "noise_std": 0.01, "relabel": False, "deterministic_summary": False, "n_envs": 2,
            "rs_max_epochs": 5, "rs_rehearsal": 0.25}
    r = world.client.post(f"{API}/runs", json=body)
    assert r.status_code == 201, r.text
    params = r.json()["params"]
    assert {k: params[k] for k in body} == body
    assert (params["n"], params["l"], params["lmbda"], params["seed"]) == (50, 5, 0.1, 0)  # GridWorld's defaults
    assert params["dqn"]["gamma"] == 0.98
    with world.sessions() as s:
        assert s.get(Run, r.json()["id"]).params == params  # stored as returned: the worker reads these
    plain = world.client.post(f"{API}/runs", json={"env": "inventory"}).json()["params"]
    assert (plain["b0_windows"], plain["rule_scope"], plain["b0_episodes"], plain["rs_fit"],
            plain["rs_scale_inputs"], plain["eval_episodes"]) == ("all", "window", 2000, "incremental", True, 100)
    export = world.client.get(f"{API}/runs/{r.json()['id']}/export").json()
    assert export["run"]["params"] == params
    csv_rows = world.client.get(f"{API}/runs/{r.json()['id']}/export",
                                params={"format": "csv", "table": "params"}).text.splitlines()
    assert f"{r.json()['id']},b0_windows,all" in csv_rows and f"{r.json()['id']},relabel,False" in csv_rows


def test_a_bad_run_parameter_is_a_422_that_names_it_and_says_what_to_fix(world: World) -> None:
    cases = [({"b0_windows": "short"}, "b0_windows", "'all' or 'full'"),
             ({"rs_fit": "sometimes"}, "rs_fit", "'incremental' or 'full'"),
             ({"eval_episodes": 0}, "eval_episodes", "greater than or equal to 1"),
             ({"relabel": 1}, "relabel", "valid boolean"),
             ({"n_envs": 65}, "n_envs", "less than or equal to 64"),
             ({"noise_std": -1}, "noise_std", "greater than or equal to 0"),
             ({"rs_max_epochs": 0}, "rs_max_epochs", "greater than or equal to 1"),
             ({"rs_rehearsal": -0.5}, "rs_rehearsal", "greater than or equal to 0"),
             ({"rs_rehearsal": "lots"}, "rs_rehearsal", "valid number")]
    for extra, field, says in cases:
        r = world.client.post(f"{API}/runs", json={"env": "gridworld", **extra})
        assert r.status_code == 422, (extra, r.text)
        assert r.json()["field"] == field and says in r.json()["detail"], r.json()
    assert world.queue.calls == []


def test_envs_describe_every_run_parameter_with_its_default_there(world: World) -> None:
    from iters.core.params import RunParams

    envs = {e["name"]: e for e in world.client.get(f"{API}/envs").json()}
    for env in envs.values():
        assert [p["name"] for p in env["params"]] == [k for k in RunParams.model_fields if k != "env"]
        assert all(p["description"] for p in env["params"])
    grid = {p["name"]: p for p in envs["gridworld"]["params"]}
    inv = {p["name"]: p for p in envs["inventory"]["params"]}
    assert grid["b0_windows"]["default"] == "full" and inv["b0_windows"]["default"] == "all"
    assert grid["b0_windows"]["kind"] == "choice" and grid["b0_windows"]["choices"] == ["all", "full"]
    assert inv["rule_scope"]["default"] == "window" and grid["rule_scope"]["default"] == "marked"
    assert (grid["eval_episodes"]["kind"], grid["eval_episodes"]["minimum"], grid["eval_episodes"]["default"]) == \
        ("integer", 1, 100)
    assert grid["relabel"]["kind"] == "boolean" and grid["dqn"]["kind"] == "object"
