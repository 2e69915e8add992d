"""The rules of the game for marks: range, length l, explanation, iteration status; edit and delete."""
from __future__ import annotations

from api_support import World

API = "/api/v1"


def _setup(world: World, T: int = 10) -> tuple[int, list[dict]]:
    run = world.create_run(l=4)
    world.worker_summary(run["id"], 1, m=2, T=T)
    return run["id"], world.trajectories(run["id"])


def _mark(world: World, run_id: int, traj_id: int, start: int, end: int, explanation: dict, index: int = 1):
    return world.client.post(f"{API}/runs/{run_id}/iterations/{index}/marks",
                             json={"trajectory_id": traj_id, "start_step": start, "end_step": end,
                                   "explanation": explanation})


def test_valid_marks_of_each_kind_are_stored(world: World) -> None:
    run_id, trajs = _setup(world)
    t0, t1 = trajs[0]["id"], trajs[1]["id"]
    assert _mark(world, run_id, t0, 0, 3, {"kind": "action"}).status_code == 201
    assert _mark(world, run_id, t1, 6, 9, {"kind": "feature", "features": ["agent_x", "orient"]}).status_code == 201
    r = _mark(world, run_id, t0, 5, 5, {"kind": "rule", "rule": "COUNT(action > 0) >= 1"})
    assert r.status_code == 201
    marks = world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()
    assert marks["total"] == 3
    assert [(m["trajectory_rank"], m["start_step"], m["end_step"], m["explanation"]["kind"])
            for m in marks["items"]] == [(0, 0, 3, "action"), (1, 6, 9, "feature"), (0, 5, 5, "rule")]
    assert marks["items"][1]["explanation"]["features"] == ["agent_x", "orient"]
    it = world.client.get(f"{API}/runs/{run_id}/iterations/1").json()
    assert it["n_marks"] == 3 and it["status"] == "awaiting_feedback"


def test_range_must_lie_inside_the_trajectory_and_span_at_most_l(world: World) -> None:
    run_id, trajs = _setup(world, T=10)
    t0 = trajs[0]["id"]
    action = {"kind": "action"}
    bad = [
        (t0, 7, 10, "end_step", "0..9"),  # past the last step
        (t0, 2, 6, "end_step", "at most l=4"),  # 5 steps > l
        (t0, 5, 4, "end_step", "before"),  # reversed
        (t0 + 1000, 0, 1, "trajectory_id", "not one of"),  # not this iteration's trajectory
    ]
    for traj, s, e, field, words in bad:
        r = _mark(world, run_id, traj, s, e, action)
        assert r.status_code == 422, r.text
        assert r.json()["field"] == field and words in r.json()["detail"], r.json()
    r = _mark(world, run_id, t0, -1, 2, action)
    assert r.status_code == 422 and r.json()["field"] == "start_step"
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 0
    assert _mark(world, run_id, t0, 6, 9, action).status_code == 201  # exactly l steps, last step


def test_trajectory_of_another_iteration_is_rejected(world: World) -> None:
    run_id, trajs = _setup(world)
    world.worker_summary(run_id, 2, m=2, T=10)
    r = _mark(world, run_id, trajs[0]["id"], 0, 1, {"kind": "action"}, index=2)
    assert r.status_code == 422 and r.json()["field"] == "trajectory_id"


def test_explanations_must_name_known_features_and_parse(world: World) -> None:
    run_id, trajs = _setup(world)
    t0 = trajs[0]["id"]
    r = _mark(world, run_id, t0, 0, 1, {"kind": "feature", "features": ["speed"]})
    assert r.status_code == 422 and "speed" in r.json()["detail"] and "agent_x" in r.json()["detail"]
    r = _mark(world, run_id, t0, 0, 1, {"kind": "feature", "features": []})
    assert r.status_code == 422
    r = _mark(world, run_id, t0, 0, 1, {"kind": "rule", "rule": "COUNT(action > 0) >"})
    assert r.status_code == 422 and r.json()["field"] == "explanation.rule"
    assert r.json()["location"]["column"] >= 19
    r = _mark(world, run_id, t0, 0, 1, {"kind": "rule", "rule": "MEAN(speed) > 1"})
    assert r.status_code == 422 and r.json()["location"] == {"line": 1, "column": 6, "pos": 5}
    r = _mark(world, run_id, t0, 0, 1, {"kind": "gesture"})
    assert r.status_code == 422
    r = _mark(world, run_id, t0, 0, 1, {"kind": "action", "features": ["x"]})
    assert r.status_code == 422
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 0


def test_marks_only_while_awaiting_feedback(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1, status="training")
    t0 = world.trajectories(run["id"])[0]["id"]
    r = _mark(world, run["id"], t0, 0, 1, {"kind": "action"})
    assert r.status_code == 409 and "training" in r.json()["detail"]
    from iters.store import iterations as it_repo

    with world.sessions() as s:
        it_repo.set_iteration_status(s, run["id"], 1, "awaiting_feedback")
    mark = _mark(world, run["id"], t0, 0, 1, {"kind": "action"}).json()
    assert world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit").status_code == 200
    base = f"{API}/runs/{run['id']}/iterations/1/marks"
    assert _mark(world, run["id"], t0, 2, 3, {"kind": "action"}).status_code == 409
    assert world.client.patch(f"{base}/{mark['id']}", json={"end_step": 2}).status_code == 409
    assert world.client.delete(f"{base}/{mark['id']}").status_code == 409
    marks = world.client.get(base).json()["items"]
    assert [(m["id"], m["start_step"], m["end_step"]) for m in marks] == [(mark["id"], 0, 1)]


def test_marks_are_closed_on_a_stopped_run(world: World) -> None:
    run_id, trajs = _setup(world)
    world.client.post(f"{API}/runs/{run_id}/stop")
    assert _mark(world, run_id, trajs[0]["id"], 0, 1, {"kind": "action"}).status_code == 409


def test_edit_and_delete_a_mark(world: World) -> None:
    run_id, trajs = _setup(world)
    base = f"{API}/runs/{run_id}/iterations/1/marks"
    mark = _mark(world, run_id, trajs[0]["id"], 0, 1, {"kind": "action"}).json()
    r = world.client.patch(f"{base}/{mark['id']}", json={"end_step": 3,
                                                         "explanation": {"kind": "feature", "features": ["goal_x"]}})
    assert r.status_code == 200, r.text
    assert (r.json()["end_step"], r.json()["explanation"]) == (3, {"kind": "feature", "features": ["goal_x"]})
    r = world.client.patch(f"{base}/{mark['id']}", json={"end_step": 9})  # would span 10 > l
    assert r.status_code == 422
    assert world.client.get(base).json()["items"][0]["end_step"] == 3  # unchanged after the bad edit
    assert world.client.delete(f"{base}/{mark['id']}").status_code == 204
    assert world.client.delete(f"{base}/{mark['id']}").status_code == 404
    assert world.client.get(base).json()["total"] == 0


def test_a_mark_moves_to_another_trajectory_in_one_patch(world: World) -> None:
    run_id, trajs = _setup(world)
    base = f"{API}/runs/{run_id}/iterations/1/marks"
    mark = _mark(world, run_id, trajs[0]["id"], 0, 1, {"kind": "action"}).json()
    r = world.client.patch(f"{base}/{mark['id']}", json={"trajectory_id": trajs[1]["id"], "start_step": 5, "end_step": 7})
    assert r.status_code == 200, r.text
    moved = r.json()
    assert (moved["id"], moved["trajectory_id"], moved["trajectory_rank"], moved["start_step"], moved["end_step"]) == (
        mark["id"], trajs[1]["id"], 1, 5, 7)
    items = world.client.get(base).json()["items"]
    assert [(m["id"], m["trajectory_id"]) for m in items] == [(mark["id"], trajs[1]["id"])]
    # not a trajectory of this iteration: 422 naming the field, the mark stays where it was
    r = world.client.patch(f"{base}/{mark['id']}", json={"trajectory_id": trajs[1]["id"] + 1000})
    assert r.status_code == 422 and r.json()["field"] == "trajectory_id"
    assert world.client.get(base).json()["items"][0]["trajectory_id"] == trajs[1]["id"]


def test_worker_reads_the_marks_as_core_specs(world: World) -> None:
    run_id, trajs = _setup(world)
    _mark(world, run_id, trajs[1]["id"], 2, 4, {"kind": "feature", "features": ["agent_y"]})
    # a rule that holds on the marked step (step 0 moves forward, action 0)
    assert _mark(world, run_id, trajs[0]["id"], 0, 0, {"kind": "rule", "rule": "COUNT(action == 0) >= 1"}).status_code == 201
    from iters.core.explanations import FeatureExplanation, RuleExplanation
    from iters.store import iterations as it_repo

    with world.sessions() as s:
        specs = it_repo.mark_specs_for_iteration(s, run_id, 1)
    assert [(m.trajectory, m.start_step, m.end_step) for m in specs] == [(1, 2, 4), (0, 0, 0)]
    assert specs[0].explanation == FeatureExplanation(("agent_y",))
    assert specs[1].explanation == RuleExplanation("COUNT(action == 0) >= 1")


def test_concurrent_marks_are_all_stored(world: World) -> None:
    import threading

    run_id, trajs = _setup(world)
    codes: list[int] = []

    def post(i: int) -> None:
        r = _mark(world, run_id, trajs[i % 2]["id"], i % 7, i % 7 + 2, {"kind": "action"})
        codes.append(r.status_code)

    threads = [threading.Thread(target=post, args=(i,)) for i in range(24)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert codes == [201] * 24
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 24


def test_a_rule_may_name_the_actions(world: World) -> None:
    r = world.client.post(f"{API}/rules/validate", json={"env": "gridworld", "rule": "COUNT(action == turn) >= 1"})
    assert r.status_code == 200 and r.json()["valid"], r.text
    run_id, trajs = _setup(world)
    assert trajs[0]["steps"][1]["action_name"] == "turn"  # the summary alternates forward, turn
    r = _mark(world, run_id, trajs[0]["id"], 1, 1, {"kind": "rule", "rule": "COUNT(action == turn) >= 1"})
    assert r.status_code == 201, r.text
    assert r.json()["explanation"]["rule"] == "COUNT(action == turn) >= 1"  # stored as typed
    r = _mark(world, run_id, trajs[0]["id"], 0, 0, {"kind": "rule", "rule": "COUNT(action == turn) >= 1"})
    assert r.status_code == 422  # step 0 moves forward: the rule does not hold there


def test_a_marks_checks_run_before_the_write_lock_is_taken(world: World, monkeypatch) -> None:
    """The range, explanation and rule checks read what does not change; only the status and count checks
    and the insert hold the write lock (SQLite's one writer, the iteration's row lock on PostgreSQL), which
    other marks and the submit wait for."""
    from sqlalchemy import text

    from iters.api.routers import marks as marks_router

    run_id, trajs = _setup(world)
    with world.sessions() as s:
        iteration_id = s.execute(text("SELECT id FROM iterations WHERE run_id = :r AND \"index\" = 1"),
                                 {"r": run_id}).scalar_one()

    def write_lock_held() -> bool:
        if world.engine.dialect.name == "sqlite":
            with world.engine.connect() as conn:
                return type(conn.connection.dbapi_connection).writer_lock.locked()
        with world.engine.connect() as conn:  # another transaction may lock the row at once, or not
            try:
                conn.execute(text("SELECT id FROM iterations WHERE id = :i FOR UPDATE NOWAIT"), {"i": iteration_id})
                return False
            except Exception:  # psycopg's LockNotAvailable, wrapped by SQLAlchemy
                return True
            finally:
                conn.rollback()

    held = []
    check = marks_router.check_rule_holds

    def spy(*args, **kwargs):
        held.append(write_lock_held())
        return check(*args, **kwargs)

    monkeypatch.setattr(marks_router, "check_rule_holds", spy)
    assert _mark(world, run_id, trajs[0]["id"], 5, 5, {"kind": "rule", "rule": "COUNT(action > 0) >= 1"}).status_code == 201
    bad = _mark(world, run_id, trajs[0]["id"], 0, 3, {"kind": "rule", "rule": "COUNT(action > 0) >= 9"})
    assert bad.status_code == 422 and held == [False, False]
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 1
