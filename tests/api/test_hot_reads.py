"""GET run and GET iterations: built once per version of their rows and cached, with an ETag (304 for a
client that has it); every change a poller must see — status, progress, a mark added or deleted — is a
new version at once, and another user's run stays a 404."""
from __future__ import annotations

from api_support import World

from iters.store import iterations as it_repo

API = "/api/v1"


def _get(world: World, path: str, etag: str | None = None, **headers: str):
    return world.client.get(f"{API}{path}", headers={**({"If-None-Match": etag} if etag else {}), **headers})


def test_get_run_is_cached_per_version_with_an_etag(world: World, monkeypatch) -> None:
    from iters.api.routers import runs as runs_router

    built = []
    real = runs_router.run_out
    monkeypatch.setattr(runs_router, "run_out", lambda run: built.append(run.id) or real(run))
    run = world.create_run()
    built.clear()
    first = _get(world, f"/runs/{run['id']}")
    assert first.status_code == 200 and first.json()["status"] == run["status"]
    etag = first.headers["etag"]
    again = _get(world, f"/runs/{run['id']}")
    assert again.headers["etag"] == etag and again.content == first.content and built == [run["id"]]
    assert _get(world, f"/runs/{run['id']}", etag).status_code == 304
    assert world.client.post(f"{API}/runs/{run['id']}/stop").status_code == 200
    stopped = _get(world, f"/runs/{run['id']}", etag)
    assert stopped.status_code == 200 and stopped.json()["status"] == "stopped" and stopped.headers["etag"] != etag


def test_get_iterations_sees_progress_and_marks_at_once(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1)
    path = f"/runs/{run['id']}/iterations"
    first = _get(world, path)
    assert first.status_code == 200 and first.json()["items"][0]["n_marks"] == 0
    etag = first.headers["etag"]
    assert _get(world, path, etag).status_code == 304
    traj = world.trajectories(run["id"])[0]["id"]
    mark = world.client.post(f"{API}{path}/1/marks", json={"trajectory_id": traj, "start_step": 0, "end_step": 1,
                                                             "explanation": {"kind": "action"}})
    assert mark.status_code == 201, mark.text
    marked = _get(world, path, etag)
    assert marked.status_code == 200 and marked.json()["items"][0]["n_marks"] == 1
    assert world.client.delete(f"{API}{path}/1/marks/{mark.json()['id']}").status_code == 204
    assert _get(world, path, marked.headers["etag"]).json()["items"][0]["n_marks"] == 0
    with world.sessions() as s:
        it_repo.ensure_iteration(s, run["id"], 2)
        it_repo.set_iteration_status(s, run["id"], 2, "training")
    before = _get(world, path)
    assert [i["index"] for i in before.json()["items"]] == [1, 2]
    with world.sessions() as s:
        it = it_repo.get_iteration(s, run["id"], 2)
        it.steps_done, it.progress = 40, 0.4
        s.commit()
    moved = _get(world, path, before.headers["etag"])
    assert moved.status_code == 200 and moved.json()["items"][1]["steps_done"] == 40


def test_another_users_run_is_the_same_404_as_a_missing_one(db_url: str) -> None:
    world = World(db_url, auth_required=True)
    try:
        alice, bob = world.new_user("alice"), world.new_user("bob")
        run = world.create_run(headers=alice)
        for path in (f"/runs/{run['id']}", f"/runs/{run['id']}/iterations"):
            assert world.client.get(f"{API}{path}", headers=alice).status_code == 200
            theirs = world.client.get(f"{API}{path}", headers=bob)
            missing = world.client.get(f"{API}{path.replace(str(run['id']), '999999')}", headers=bob)
            assert theirs.status_code == missing.status_code == 404
            assert theirs.json()["detail"].replace(str(run["id"]), "N") == missing.json()["detail"].replace("999999", "N")
    finally:
        world.close()
