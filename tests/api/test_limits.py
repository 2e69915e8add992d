"""Hostile or careless input is a 4xx that says what to fix: rule nesting depth, NUL in a UI path,
strict integer types, marks per iteration, event streams per user, 405 Allow headers, one 404 text
for "missing" and "not yours", and GET marks in a constant number of queries."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
import pytest
import uvicorn
from api_support import World
from fastapi.testclient import TestClient
from sqlalchemy import event

from iters.api.app import create_app
from iters.core.rules import RuleError, parse_rule
from iters.core.rules.parser import MAX_RULE_DEPTH
from iters.settings import Settings
from iters.store.migrate import upgrade_db

API = "/api/v1"
DEEP = "COUNT(" + "-" * 990 + "action) > 0"


def _setup(world: World, T: int = 10, **params) -> tuple[int, list[dict]]:
    run = world.create_run(l=4, **params)
    world.worker_summary(run["id"], 1, m=2, T=T)
    return run["id"], world.trajectories(run["id"])


def _mark(world: World, run_id: int, traj_id: int, start: int = 0, end: int = 1, explanation: dict | None = None,
          headers: dict | None = None):
    return world.client.post(f"{API}/runs/{run_id}/iterations/1/marks", headers=headers or {},
                             json={"trajectory_id": traj_id, "start_step": start, "end_step": end,
                                   "explanation": explanation or {"kind": "action"}})


# ---- rule nesting depth -------------------------------------------------------------------------
def test_the_parser_limits_nesting_depth_with_a_message_saying_the_limit() -> None:
    ok = "COUNT(" + "-" * (MAX_RULE_DEPTH - 10) + "action) > 0"
    parse_rule(ok, ["x"])
    for text in (DEEP, "COUNT(" + "-" * (MAX_RULE_DEPTH + 5) + "action) > 0",
                 "COUNT(" + "x + " * 900 + "x) > 0", "COUNT(" + "NOT " * 800 + "x > 0) > 0",
                 " AND ".join(["COUNT(x > 0) > 0"] * 400), "COUNT(" + "prev(" * 300 + "x" + ")" * 300 + ") > 0"):
        with pytest.raises(RuleError) as e:
            parse_rule(text, ["x"])
        assert f"at most {MAX_RULE_DEPTH}" in e.value.message, e.value.message


def test_parse_rule_never_lets_a_recursion_error_escape(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from iters.core.rules import parser

    monkeypatch.setattr(parser, "MAX_RULE_DEPTH", 10_000)
    old = sys.getrecursionlimit()
    try:
        sys.setrecursionlimit(200)
        with pytest.raises(RuleError, match="nested too deeply"):
            parser._parse_cached.__wrapped__("COUNT(" + "-" * 400 + "x) > 0", ("x",))
    finally:
        sys.setrecursionlimit(old)


def test_deeply_nested_rules_are_4xx_in_validate_add_and_edit(world: World) -> None:
    run_id, trajs = _setup(world)
    r = world.client.post(f"{API}/rules/validate", json={"env": "gridworld", "rule": DEEP})
    assert r.status_code == 200 and r.json()["valid"] is False, r.text
    assert f"at most {MAX_RULE_DEPTH}" in r.json()["error"]
    r = world.client.post(f"{API}/rules/validate", json={"trajectory_id": trajs[0]["id"], "rule": DEEP})
    assert r.status_code == 200 and r.json()["valid"] is False, r.text
    r = _mark(world, run_id, trajs[0]["id"], explanation={"kind": "rule", "rule": DEEP})
    assert r.status_code == 422 and f"at most {MAX_RULE_DEPTH}" in r.json()["detail"], r.text
    mark = _mark(world, run_id, trajs[0]["id"]).json()
    r = world.client.patch(f"{API}/runs/{run_id}/iterations/1/marks/{mark['id']}",
                           json={"explanation": {"kind": "rule", "rule": DEEP}})
    assert r.status_code == 422 and f"at most {MAX_RULE_DEPTH}" in r.json()["detail"], r.text


# ---- UI paths ---------------------------------------------------------------------------------
def test_a_nul_byte_in_a_ui_path_is_404_not_500(tmp_path: Path) -> None:
    ui = tmp_path / "dist"
    (ui / "assets").mkdir(parents=True)
    (ui / "index.html").write_text("<html>ITERS UI</html>")
    url = f"sqlite:///{tmp_path / 'ui.db'}"
    upgrade_db(url)
    app = create_app(Settings(database_url=url, static_dir=ui), queue=None)
    with TestClient(app, raise_server_exceptions=False) as c:
        for path in ("/%00", "/assets/%00.js", "/a%00b/c", "/%2500"):
            r = c.get(path)
            assert r.status_code in (200, 404), (path, r.status_code, r.text)
            assert r.status_code == 404 or r.text == "<html>ITERS UI</html>"
        assert c.get("/%00").status_code == 404


# ---- strict types ----------------------------------------------------------------------------
@pytest.mark.parametrize("field, value", [
    ("k", "1000"), ("k", True), ("n", "3"), ("m", False), ("l", 4.5), ("seed", "1"), ("lmbda", True),
    ("lmbda", "0.5"), ("auto", 1), ("auto", "true"), ("evaluate_baselines", 0),
])
def test_run_parameters_are_strictly_typed(world: World, field: str, value: object) -> None:
    r = world.client.post(f"{API}/runs", json={"env": "gridworld", "k": 100, field: value})
    assert r.status_code == 422, (field, value, r.text)
    assert r.json()["field"] == field
    assert world.client.get(f"{API}/runs").json()["total"] == 0


def test_a_float_lambda_may_be_written_as_an_integer(world: World) -> None:
    assert world.client.post(f"{API}/runs", json={"env": "gridworld", "k": 100, "lmbda": 1}).status_code == 201


def test_mark_and_validate_fields_are_strictly_typed(world: World) -> None:
    run_id, trajs = _setup(world)
    t0 = trajs[0]["id"]
    for body in ({"trajectory_id": str(t0), "start_step": 0, "end_step": 1},
                 {"trajectory_id": t0, "start_step": "0", "end_step": 1},
                 {"trajectory_id": t0, "start_step": 0, "end_step": True}):
        r = world.client.post(f"{API}/runs/{run_id}/iterations/1/marks",
                              json={**body, "explanation": {"kind": "action"}})
        assert r.status_code == 422, (body, r.text)
    mark = _mark(world, run_id, t0).json()
    r = world.client.patch(f"{API}/runs/{run_id}/iterations/1/marks/{mark['id']}", json={"end_step": "2"})
    assert r.status_code == 422, r.text
    r = world.client.post(f"{API}/rules/validate", json={"run_id": str(run_id), "rule": "COUNT(action > 0) > 1"})
    assert r.status_code == 422, r.text


# ---- marks per iteration ---------------------------------------------------------------------
def test_marks_per_iteration_are_capped(db_url: str) -> None:
    w = World(db_url, max_marks_per_iteration=3)
    try:
        run_id, trajs = _setup(w)
        for i in range(3):
            assert _mark(w, run_id, trajs[0]["id"], i, i).status_code == 201
        r = _mark(w, run_id, trajs[0]["id"], 5, 5)
        assert r.status_code == 409, r.text
        assert "3 marks" in r.json()["detail"] and "at most 3" in r.json()["detail"]
        assert w.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 3
        mark = w.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["items"][0]
        assert w.client.delete(f"{API}/runs/{run_id}/iterations/1/marks/{mark['id']}").status_code == 204
        assert _mark(w, run_id, trajs[0]["id"], 5, 5).status_code == 201
    finally:
        w.close()


def test_the_default_cap_on_marks_is_a_few_hundred() -> None:
    assert 50 <= Settings().max_marks_per_iteration <= 1000


# ---- event streams per user ------------------------------------------------------------------
class _Server:
    """The app on a real socket (the test client buffers whole responses, so streams cannot overlap)."""

    def __init__(self, app) -> None:
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> str:
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.02)
        port = self.server.servers[0].sockets[0].getsockname()[1]
        return f"http://127.0.0.1:{port}"

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=20)


def test_event_streams_per_user_are_capped(db_url: str) -> None:
    w = World(db_url, auth_required=True, max_event_streams_per_user=2)
    try:
        alice, bob = w.new_user("alice"), w.new_user("bob")
        run = w.create_run(headers=alice)
        bob_run = w.create_run(headers=bob)
        with _Server(w.app) as base, httpx.Client(base_url=base, timeout=20) as c:
            url = f"{API}/runs/{run['id']}/events?timeout=30"
            streams = [c.stream("GET", url, headers=alice) for _ in range(2)]
            opened = [s.__enter__() for s in streams]
            assert [r.status_code for r in opened] == [200, 200]
            third = c.get(url, headers=alice)
            assert third.status_code == 429, third.text
            assert "2" in third.json()["detail"] and third.headers.get("retry-after")
            # another user is not affected
            with c.stream("GET", f"{API}/runs/{bob_run['id']}/events?timeout=1", headers=bob) as r:
                assert r.status_code == 200
            streams[0].__exit__(None, None, None)  # the client goes away: its slot is freed
            deadline = time.monotonic() + 10
            while True:
                r = c.get(f"{API}/runs/{run['id']}/events?timeout=0.2", headers=alice)
                if r.status_code == 200 or time.monotonic() > deadline:
                    break
                time.sleep(0.1)
            assert r.status_code == 200, r.text
            streams[1].__exit__(None, None, None)
    finally:
        w.close()


# ---- 405 and 404 -----------------------------------------------------------------------------
def test_405_lists_every_allowed_method(world: World) -> None:
    run_id, trajs = _setup(world)
    mark = _mark(world, run_id, trajs[0]["id"]).json()
    cases = {
        f"{API}/runs/{run_id}": ({"GET", "DELETE"}, "put"),
        f"{API}/runs": ({"GET", "POST"}, "delete"),
        f"{API}/runs/{run_id}/iterations/1/marks/{mark['id']}": ({"PATCH", "DELETE"}, "get"),
        f"{API}/runs/{run_id}/iterations/1/marks": ({"GET", "POST"}, "put"),
    }
    for url, (methods, wrong) in cases.items():
        r = world.client.request(wrong, url)
        assert r.status_code == 405, (url, r.text)
        allowed = {m.strip() for m in r.headers["allow"].split(",")}
        assert methods <= allowed and wrong.upper() not in allowed, (url, r.headers["allow"])
        assert r.json()["code"] == "method_not_allowed"


def test_validate_answers_the_same_404_for_missing_and_not_yours(auth_world: World) -> None:
    w = auth_world
    alice, bob = w.new_user("alice"), w.new_user("bob")
    run = w.create_run(headers=alice)
    w.worker_summary(run["id"], 1)
    traj = w.trajectories(run["id"], headers=alice)[0]["id"]
    rule = "COUNT(action > 0) > 1"

    def validate(**body):
        return w.client.post(f"{API}/rules/validate", headers=bob, json={"rule": rule, **body})

    theirs, missing = validate(trajectory_id=traj), validate(trajectory_id=traj + 100_000)
    assert theirs.status_code == missing.status_code == 404
    assert theirs.json()["detail"].replace(str(traj), "N") == missing.json()["detail"].replace(str(traj + 100_000), "N")
    theirs, missing = validate(run_id=run["id"]), validate(run_id=run["id"] + 100_000)
    assert theirs.status_code == missing.status_code == 404
    assert (theirs.json()["detail"].replace(str(run["id"]), "N")
            == missing.json()["detail"].replace(str(run["id"] + 100_000), "N"))


# ---- GET marks: no N+1 -------------------------------------------------------------------------
def test_listing_marks_takes_a_constant_number_of_queries(auth_world: World) -> None:
    w = auth_world
    users = [w.new_user(f"u{i}") for i in range(1)]
    run = w.create_run(headers=users[0])
    w.worker_summary(run["id"], 1, m=2, T=10)
    traj = w.trajectories(run["id"], headers=users[0])[0]["id"]
    statements: list[str] = []

    def count(*args) -> None:
        statements.append(args[2])

    url = f"{API}/runs/{run['id']}/iterations/1/marks"
    results = []
    for n in (1, 8):
        while w.client.get(url, headers=users[0]).json()["total"] < n:
            assert _mark(w, run["id"], traj, headers=users[0]).status_code == 201
        w.client.get(url, headers=users[0])  # warm the token cache
        statements.clear()
        event.listen(w.engine, "before_cursor_execute", count)
        try:
            r = w.client.get(url, headers=users[0])
        finally:
            event.remove(w.engine, "before_cursor_execute", count)
        assert r.status_code == 200 and r.json()["total"] == n
        assert all(m["author"] == "u0" for m in r.json()["items"])
        results.append(len(statements))
    assert results[0] == results[1], results


def test_validate_takes_no_empty_env(world: World) -> None:
    """The schema names the environments; an empty name is not one of them (not "take the run's")."""
    run = world.create_run()
    r = world.client.post(f"{API}/rules/validate", json={"env": "", "run_id": run["id"], "rule": "COUNT(action > 0) > 1"})
    assert r.status_code == 422 and r.json()["field"] == "env", r.text
    r = world.client.post(f"{API}/rules/validate", json={"run_id": run["id"], "rule": "COUNT(action > 0) > 1"})
    assert r.status_code == 200 and r.json()["valid"] is True


def test_an_unexpected_error_is_a_json_500_without_internals(sqlite_url: str) -> None:
    from iters.api.catalog import RegistryCatalog

    class Broken(RegistryCatalog):
        def list_tasks(self):  # a bug somewhere below a route
            raise RuntimeError("boom at /srv/iters/secret.py on host-7:1234")

    upgrade_db(sqlite_url)
    app = create_app(Settings(database_url=sqlite_url), queue=None, catalog=Broken())
    with TestClient(app, raise_server_exceptions=False) as c:
        r = c.get(f"{API}/envs")
    assert r.status_code == 500 and r.json()["code"] == "internal_error", r.text
    assert "boom" not in r.text and "/srv" not in r.text and "Traceback" not in r.text
