"""Submit is idempotent: retried or concurrent submits enqueue the shaping step exactly once."""
from __future__ import annotations

import threading

from api_support import World

from iters.queue import APPLY_FEEDBACK

API = "/api/v1"


def test_retried_submit_enqueues_once(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    t0 = world.trajectories(run["id"])[0]["id"]
    world.client.post(f"{API}/runs/{run['id']}/iterations/1/marks",
                      json={"trajectory_id": t0, "start_step": 0, "end_step": 1, "explanation": {"kind": "action"}})
    first = world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit")
    second = world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit")
    assert first.status_code == second.status_code == 200
    assert first.json()["enqueued"] is True and second.json()["enqueued"] is False
    assert first.json()["iteration"]["status"] == "shaping" and first.json()["iteration"]["n_marks"] == 1
    assert world.queue.named(APPLY_FEEDBACK) == [{"run_id": run["id"], "iteration": 1}]
    assert world.client.get(f"{API}/runs/{run['id']}").json()["status"] == "running"
    # after the worker is done with it, a late retry is still a no-op
    from iters.store import iterations as it_repo

    with world.sessions() as s:
        it_repo.set_iteration_status(s, run["id"], 1, "done")
    third = world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit")
    assert third.status_code == 200 and third.json()["enqueued"] is False
    assert len(world.queue.named(APPLY_FEEDBACK)) == 1


def test_concurrent_submits_enqueue_once(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    results: list[int] = []
    barrier = threading.Barrier(8)

    def go() -> None:
        barrier.wait()
        r = world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit")
        results.append(r.status_code if r.status_code != 200 else int(r.json()["enqueued"]))

    threads = [threading.Thread(target=go) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(results) == [0] * 7 + [1], results
    assert len(world.queue.named(APPLY_FEEDBACK)) == 1


def test_submit_with_zero_marks_is_allowed(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    r = world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit")
    assert r.status_code == 200 and r.json()["enqueued"] is True


def test_submit_while_training_is_409(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1, status="training")
    r = world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit")
    assert r.status_code == 409 and "training" in r.json()["detail"]
    assert world.queue.named(APPLY_FEEDBACK) == []


def test_queue_down_on_submit_keeps_marks_and_allows_a_retry(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    t0 = world.trajectories(run["id"])[0]["id"]
    world.client.post(f"{API}/runs/{run['id']}/iterations/1/marks",
                      json={"trajectory_id": t0, "start_step": 0, "end_step": 1, "explanation": {"kind": "action"}})
    world.queue.fail = True
    r = world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit")
    assert r.status_code == 503 and "marks are kept" in r.json()["detail"]
    it = world.client.get(f"{API}/runs/{run['id']}/iterations/1").json()
    assert it["status"] == "awaiting_feedback" and it["n_marks"] == 1
    world.queue.fail = False
    r = world.client.post(f"{API}/runs/{run['id']}/iterations/1/submit")
    assert r.status_code == 200 and r.json()["enqueued"] is True
    assert len(world.queue.named(APPLY_FEEDBACK)) == 1
