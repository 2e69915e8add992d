"""Environments, rule validation, live events, export, body limits, UI serving, the OpenAPI dump."""
from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from api_support import World
from fastapi.testclient import TestClient

from iters.api.app import create_app
from iters.settings import Settings
from iters.store import iterations as it_repo
from iters.store.migrate import upgrade_db

API = "/api/v1"


def test_envs_describe_features_actions_defaults_and_explanations(world: World) -> None:
    envs = {e["name"]: e for e in world.client.get(f"{API}/envs").json()}
    assert {"gridworld", "inventory", "highway"} <= set(envs)
    g = envs["gridworld"]
    assert [f["name"] for f in g["features"]] == ["agent_x", "agent_y", "goal_x", "goal_y", "orient"]
    assert all(f["kind"] in ("discrete", "continuous") and f["low"] <= f["high"] for f in g["features"])
    assert g["actions"] == ["forward", "turn"] and g["defaults"]["k"] == 20000
    assert set(g["explanation_kinds"]) == {"feature", "action", "rule"}
    assert g["renderer"] == "gridworld" and g["has_true_reward"] is True and g["window_size"] == 36
    assert envs["inventory"]["window_size"] == 16


def test_rules_validate_positions_and_matching_steps(world: World) -> None:
    ok = world.client.post(f"{API}/rules/validate", json={"env": "inventory", "rule": "COUNT(action > 0) > 5"})
    assert ok.status_code == 200 and ok.json()["valid"] is True and "stock" in ok.json()["fields"]
    bad = world.client.post(f"{API}/rules/validate", json={"env": "inventory", "rule": "COUNT(stok > 0) > 5"}).json()
    assert bad["valid"] is False and bad["location"] == {"line": 1, "column": 7, "pos": 6} and "stok" in bad["error"]
    two_lines = world.client.post(f"{API}/rules/validate",
                                  json={"env": "gridworld", "rule": "COUNT(action > 0) > 1 AND\nMAX(agent_x) >"}).json()
    assert two_lines["valid"] is False and two_lines["location"]["line"] == 2
    assert world.client.post(f"{API}/rules/validate", json={"env": "nope", "rule": "x"}).status_code == 422
    assert world.client.post(f"{API}/rules/validate", json={"rule": "COUNT(action > 0) > 1"}).status_code == 422
    # matching steps on a stored trajectory: actions alternate forward/turn (0,1,0,1,...), l=4 windows
    run = world.create_run(l=4)
    world.worker_summary(run["id"], 1, m=1, T=10)
    traj = world.trajectories(run["id"])[0]
    r = world.client.post(f"{API}/rules/validate",
                          json={"trajectory_id": traj["id"], "rule": "COUNT(action > 0) >= 2"}).json()
    assert r["valid"] is True and r["matching_steps"] == list(range(10))
    r = world.client.post(f"{API}/rules/validate",
                          json={"trajectory_id": traj["id"], "rule": "COUNT(action > 0) >= 3"}).json()
    assert r["matching_steps"] == []
    steps = traj["steps"]
    target = steps[3]["features"]["agent_x"]
    r = world.client.post(f"{API}/rules/validate", json={
        "trajectory_id": traj["id"], "rule": f"COUNT(agent_x == {target}) >= 1"}).json()
    assert 3 in r["matching_steps"]


def test_events_stream_progress_and_status_until_the_run_ends(world: World, monkeypatch: pytest.MonkeyPatch) -> None:
    from iters.api import events as events_module

    run = world.create_run()
    world.worker_summary(run["id"], 1, status="training")
    polls = threading.Semaphore(0)
    snapshot = events_module._snapshot

    def counted_snapshot(*args, **kwargs):  # lets the writer wait for the stream's next poll, not a clock
        try:
            return snapshot(*args, **kwargs)
        finally:
            polls.release()

    monkeypatch.setattr(events_module, "_snapshot", counted_snapshot)

    def next_poll() -> None:
        """Return once a poll that began after the last write has finished (polls run one at a time)."""
        while polls.acquire(blocking=False):  # forget polls that finished before now
            pass
        for _ in range(2):  # the first may have begun before the write
            assert polls.acquire(timeout=20), "the event stream stopped polling"

    def worker() -> None:  # another "process" writing to the store; the stream polls every 50 ms
        assert polls.acquire(timeout=20), "the event stream never polled"
        with world.sessions() as s:
            it_repo.set_progress(s, run["id"], 1, 0.5, 50)
            next_poll()
            it_repo.set_iteration_status(s, run["id"], 1, "awaiting_feedback")
            next_poll()
        world.client.post(f"{API}/runs/{run['id']}/stop")

    t = threading.Thread(target=worker)
    t.start()
    r = world.client.get(f"{API}/runs/{run['id']}/events", params={"timeout": 20})
    t.join()
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
    events = []
    for block in r.text.replace("\r\n", "\n").split("\n\n"):
        lines = dict(line.split(": ", 1) for line in block.split("\n") if ": " in line and not line.startswith(":"))
        if "event" in lines:
            events.append((lines["event"], json.loads(lines["data"])))
    its = [e for k, e in events if k == "iteration"]
    runs = [e["status"] for k, e in events if k == "run"]
    progress = [i["progress"] for i in its]
    assert progress[0] == 0.0 and progress == sorted(progress) and 0.5 in progress
    assert its[-1]["status"] == "awaiting_feedback" and its[-1]["progress"] == 1.0
    assert runs[0] == "running" and runs[-1] == "stopped" and "awaiting_feedback" in runs


def test_events_stream_ends_after_its_timeout(world: World) -> None:
    run = world.create_run()
    t0 = time.monotonic()
    r = world.client.get(f"{API}/runs/{run['id']}/events", params={"timeout": 0.3})
    assert r.status_code == 200 and "event: run" in r.text and time.monotonic() - t0 < 5


def test_export_json_and_csv(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    traj = world.trajectories(run["id"])[1]["id"]
    world.client.post(f"{API}/runs/{run['id']}/iterations/1/marks", json={
        "trajectory_id": traj, "start_step": 2, "end_step": 4, "explanation": {"kind": "feature", "features": ["orient"]}})
    data = world.client.get(f"{API}/runs/{run['id']}/export").json()
    assert data["run"]["id"] == run["id"] and data["iterations"][0]["metrics"]["env_return"] == -10.0
    assert [(m["iteration"], m["trajectory_rank"], m["start_step"], m["end_step"]) for m in data["marks"]] == [(1, 1, 2, 4)]
    r = world.client.get(f"{API}/runs/{run['id']}/export", params={"format": "csv"})
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert rows[0]["kind"] == "feature" and rows[0]["features"] == "orient" and rows[0]["end_step"] == "4"
    r = world.client.get(f"{API}/runs/{run['id']}/export", params={"format": "csv", "table": "iterations"})
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert rows[0]["iteration"] == "1" and rows[0]["n_marks"] == "1" and rows[0]["env_return"] == "-10.0"
    assert world.client.get(f"{API}/runs/{run['id']}/export", params={"format": "xml"}).status_code == 422


def test_request_bodies_over_the_limit_are_413_and_store_nothing(world: World) -> None:
    big = {"env": "gridworld", "name": "x" * 150, "env_kwargs": {}, "dqn": {}, "pad": "y" * 250_000}
    r = world.client.post(f"{API}/runs", json=big)
    assert r.status_code == 413 and "limit" in r.json()["detail"]

    def chunks():  # no Content-Length: counted while streaming
        for _ in range(30):
            yield b" " * 10_000

    r = world.client.post(f"{API}/runs", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert world.client.get(f"{API}/runs").json()["total"] == 0
    r = world.client.post(f"{API}/runs", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422 and "JSON" in r.json()["detail"]


def test_static_ui_with_spa_fallback(tmp_path: Path) -> None:
    ui = tmp_path / "dist"
    (ui / "assets").mkdir(parents=True)
    (ui / "index.html").write_text("<html>ITERS UI</html>")
    (ui / "assets" / "app.js").write_text("console.log(1)")
    url = f"sqlite:///{tmp_path / 'ui.db'}"
    upgrade_db(url)
    app = create_app(Settings(database_url=url, static_dir=ui), queue=None)
    with TestClient(app) as c:
        assert c.get("/").text == "<html>ITERS UI</html>"
        assert c.get("/runs/12/review").text == "<html>ITERS UI</html>"  # client-side route
        assert c.get("/assets/app.js").text == "console.log(1)"
        assert c.get("/../../etc/passwd").text == "<html>ITERS UI</html>"
        assert c.get("/api/v1/nope").status_code == 404
        assert c.get("/api/v1/healthz").json()["database"] is True


def test_openapi_dump_command() -> None:
    out = subprocess.run([sys.executable, "-m", "iters.api.openapi"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    paths = doc["paths"]
    for p in ["/api/v1/envs", "/api/v1/runs", "/api/v1/runs/{run_id}/iterations/{index}/trajectories",
              "/api/v1/runs/{run_id}/iterations/{index}/marks/{mark_id}", "/api/v1/rules/validate",
              "/api/v1/runs/{run_id}/events", "/api/v1/runs/{run_id}/export"]:
        assert p in paths, p
    assert "TrajectoryOut" in doc["components"]["schemas"]


def test_trajectories_etag_and_cache_invalidation(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1, m=1, T=5)
    url = f"{API}/runs/{run['id']}/iterations/1/trajectories"
    first = world.client.get(url)
    etag = first.headers["etag"]
    assert world.client.get(url, headers={"If-None-Match": etag}).status_code == 304
    with world.sessions() as s:
        it_repo.set_trajectory_shaping(s, run["id"], 1, 0, [-1.0] * 5)
    again = world.client.get(url, headers={"If-None-Match": etag})
    assert again.status_code == 200 and again.headers["etag"] != etag
    assert again.json()["items"][0]["steps"][0]["shaping"] == -1.0
