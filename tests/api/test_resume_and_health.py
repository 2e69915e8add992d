"""Resuming a stopped or failed run, a rejected mark's status and reason in its JSON, and a /healthz that
reports the database and the broker."""
from __future__ import annotations

from pathlib import Path

from api_support import World
from fastapi.testclient import TestClient

from iters.api.app import create_app
from iters.queue import APPLY_FEEDBACK, START_RUN, TRAIN_ITERATION
from iters.settings import Settings
from iters.store import iterations as it_repo
from iters.store import runs as runs_repo
from iters.store.migrate import upgrade_db

API = "/api/v1"


def _fail(world: World, run_id: int, index: int, phase: str) -> None:
    """What the worker does when a phase used up its attempts."""
    with world.sessions() as s:
        it = it_repo.ensure_iteration(s, run_id, index)
        it.phases_done = ["init"] if index == 1 else []
        it.claims = [{"phase": phase, "worker": "w", "attempt": n} for n in (1, 2, 3)]
        s.commit()
        it_repo.set_iteration_status(s, run_id, index, "failed", error=f"{phase} attempt 3 of 3 failed")


def test_resume_a_failed_run(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    _fail(world, run["id"], 1, "train")
    assert world.client.get(f"{API}/runs/{run['id']}").json()["status"] == "failed"
    world.queue.calls.clear()
    r = world.client.post(f"{API}/runs/{run['id']}/resume")
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "running" and r.json()["error"] is None
    assert world.queue.calls == [(TRAIN_ITERATION, {"run_id": run["id"], "iteration": 1})]
    assert world.client.get(f"{API}/runs/{run['id']}/iterations/1").json()["status"] == "training"
    # idempotent: a run that is going on is left as it is
    assert world.client.post(f"{API}/runs/{run['id']}/resume").json()["status"] == "running"
    assert len(world.queue.calls) == 1
    # a failed feedback phase resumes at the feedback
    world.worker_summary(run["id"], 1)
    _fail(world, run["id"], 1, "feedback")
    assert world.client.post(f"{API}/runs/{run['id']}/resume").status_code == 200
    assert world.queue.calls[-1] == (APPLY_FEEDBACK, {"run_id": run["id"], "iteration": 1})
    # not someone else's run
    other = World.new_user(world, "mallory")
    assert world.client.post(f"{API}/runs/{run['id']}/resume", headers=other).status_code in (401, 404)


def test_resume_a_stopped_run_and_refuse_a_done_one(world: World) -> None:
    run = world.create_run()
    assert world.client.post(f"{API}/runs/{run['id']}/stop").json()["status"] == "stopped"
    world.queue.calls.clear()
    r = world.client.post(f"{API}/runs/{run['id']}/resume")
    assert r.status_code == 200 and r.json()["status"] == "queued"
    assert world.queue.calls == [(START_RUN, {"run_id": run["id"]})]
    world.worker_summary(run["id"], 1)
    world.client.post(f"{API}/runs/{run['id']}/stop")
    r = world.client.post(f"{API}/runs/{run['id']}/resume")
    assert r.status_code == 200 and r.json()["status"] == "awaiting_feedback"
    with world.sessions() as s:
        runs_repo.set_run_status(s, run["id"], "done")
    r = world.client.post(f"{API}/runs/{run['id']}/resume")
    assert r.status_code == 409 and "nothing left to resume" in r.json()["detail"]


def test_resume_while_the_broker_is_down_keeps_the_run_resumed(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    _fail(world, run["id"], 1, "train")
    world.queue.fail = True
    r = world.client.post(f"{API}/runs/{run['id']}/resume")
    assert r.status_code == 503 and r.json()["code"] == "queue_unavailable"
    assert world.client.get(f"{API}/runs/{run['id']}").json()["status"] == "running"
    with world.sessions() as s:  # the worker's sweep sends it as soon as the broker is back
        assert it_repo.get_iteration(s, run["id"], 1).enqueue_failed_at is not None
    assert world.client.get(f"{API}/runs/{run['id']}/iterations/1").json()["enqueue_failed_at"] is not None


def test_a_rejected_mark_shows_its_status_and_reason_until_edited(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    traj = world.trajectories(run["id"])[0]
    url = f"{API}/runs/{run['id']}/iterations/1/marks"
    mark = world.client.post(url, json={"trajectory_id": traj["id"], "start_step": 0, "end_step": 2,
                                        "explanation": {"kind": "action"}}).json()
    assert (mark["status"], mark["reason"]) == ("pending", None)
    with world.sessions() as s:  # what the worker does with a mark the core rejects
        it_repo.begin_feedback(s, run["id"], 1)
        it_repo.hand_back_feedback(s, run["id"], 1, {mark["id"]: "the marked steps do not satisfy their rule"})
    listed = world.client.get(url).json()["items"]
    assert listed[0]["status"] == "rejected" and "do not satisfy" in listed[0]["reason"]
    assert world.client.get(f"{API}/runs/{run['id']}").json()["status"] == "awaiting_feedback"
    r = world.client.patch(f"{url}/{mark['id']}", json={"end_step": 1})
    assert r.status_code == 200 and (r.json()["status"], r.json()["reason"]) == ("pending", None)


def test_healthz_reports_the_broker_and_the_database(world: World) -> None:
    world.queue.ping = lambda: True  # type: ignore[attr-defined]
    r = world.client.get(f"{API}/healthz")
    assert r.status_code == 200 and r.json()["status"] == "ok" and r.json()["broker"] is True
    world.queue.ping = lambda: False  # type: ignore[attr-defined]
    r = world.client.get(f"{API}/healthz")
    assert r.status_code == 503
    assert r.json()["status"] == "degraded" and r.json()["down"] == ["broker"] and r.json()["database"] is True

    def no_db():
        raise ConnectionError("database down (test)")

    world.app.state.iters.read_sessions = no_db
    r = world.client.get(f"{API}/healthz")
    assert r.status_code == 503 and r.json()["down"] == ["database", "broker"]


def test_healthz_pings_the_real_broker(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'h.db'}"
    upgrade_db(url)
    for broker, up in (("redis://127.0.0.1:6379/15", True), ("redis://127.0.0.1:1/0", False)):
        app = create_app(Settings(database_url=url, broker_url=broker))
        with TestClient(app) as c:
            r = c.get(f"{API}/healthz")
        assert (r.status_code, r.json()["broker"]) == ((200, True) if up else (503, False)), r.text
