"""``Idempotency-Key`` on mark POSTs: a retried request (same key, same body) gets the first answer
again and stores nothing new; the same key with another body is a 422."""
from __future__ import annotations

from api_support import World

API = "/api/v1"


def _setup(world: World) -> tuple[int, int]:
    run = world.create_run(l=4)
    world.worker_summary(run["id"], 1, m=2, T=10)
    return run["id"], world.trajectories(run["id"])[0]["id"]


def _post(world: World, run_id: int, body: dict, key: str | None, headers: dict | None = None):
    h = {**(headers or {}), **({"Idempotency-Key": key} if key is not None else {})}
    return world.client.post(f"{API}/runs/{run_id}/iterations/1/marks", json=body, headers=h)


def test_a_retried_mark_post_returns_the_same_201_and_stores_one_mark(world: World) -> None:
    run_id, traj = _setup(world)
    body = {"trajectory_id": traj, "start_step": 1, "end_step": 3, "explanation": {"kind": "action"}}
    first = _post(world, run_id, body, "2f1c-retry-1")
    again = _post(world, run_id, body, "2f1c-retry-1")
    assert first.status_code == again.status_code == 201, again.text
    assert again.json() == first.json()
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 1
    # another key (or none) is another mark
    assert _post(world, run_id, body, "2f1c-retry-2").json()["id"] != first.json()["id"]
    assert _post(world, run_id, body, None).status_code == 201
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 3


def test_a_key_reused_for_another_body_is_422(world: World) -> None:
    run_id, traj = _setup(world)
    body = {"trajectory_id": traj, "start_step": 1, "end_step": 3, "explanation": {"kind": "action"}}
    first = _post(world, run_id, body, "k-1")
    r = _post(world, run_id, {**body, "end_step": 4}, "k-1")
    assert r.status_code == 422, r.text
    assert "Idempotency-Key" in r.json()["detail"] and str(first.json()["id"]) in r.json()["detail"]
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 1


def test_a_retry_after_the_submit_still_gets_its_201(world: World) -> None:
    run_id, traj = _setup(world)
    body = {"trajectory_id": traj, "start_step": 0, "end_step": 0, "explanation": {"kind": "action"}}
    first = _post(world, run_id, body, "late-retry")
    assert world.client.post(f"{API}/runs/{run_id}/iterations/1/submit").status_code == 200
    again = _post(world, run_id, body, "late-retry")
    assert again.status_code == 201 and again.json()["id"] == first.json()["id"], again.text
    assert _post(world, run_id, body, "new-after-submit").status_code == 409


def test_keys_are_per_user(auth_world: World) -> None:
    """Two users' keys never collide (each user's runs are their own, and so are the keys)."""
    w = auth_world
    alice = w.new_user("alice")
    run = w.create_run(headers=alice)
    w.worker_summary(run["id"], 1, m=1, T=5)
    traj = w.trajectories(run["id"], headers=alice)[0]["id"]
    body = {"trajectory_id": traj, "start_step": 0, "end_step": 0, "explanation": {"kind": "action"}}
    assert _post(w, run["id"], body, "shared", alice).status_code == 201
    bob = w.new_user("bob")
    assert _post(w, run["id"], body, "shared", bob).status_code == 404


def test_a_malformed_key_is_422(world: World) -> None:
    run_id, traj = _setup(world)
    body = {"trajectory_id": traj, "start_step": 0, "end_step": 0, "explanation": {"kind": "action"}}
    r = _post(world, run_id, body, "x" * 300)
    assert r.status_code == 422 and "Idempotency-Key" in r.text, r.text
    r = _post(world, run_id, body, "")
    assert r.status_code == 422, r.text


def test_the_same_key_sent_at_once_from_many_threads_stores_one_mark(world: World) -> None:
    import threading

    run_id, traj = _setup(world)
    body = {"trajectory_id": traj, "start_step": 2, "end_step": 2, "explanation": {"kind": "action"}}
    answers: list = []

    def post() -> None:
        answers.append(_post(world, run_id, body, "burst"))

    threads = [threading.Thread(target=post) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [r.status_code for r in answers] == [201] * 8, [r.text for r in answers]
    assert len({r.json()["id"] for r in answers}) == 1
    assert world.client.get(f"{API}/runs/{run_id}/iterations/1/marks").json()["total"] == 1
