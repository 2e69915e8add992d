"""Access: bearer tokens (stored hashed), another user's run is 404, local mode needs no token."""
from __future__ import annotations

from api_support import World
from sqlalchemy import select

from iters.store.models import User

API = "/api/v1"


def test_tokens_are_required_and_stored_hashed(auth_world: World) -> None:
    w = auth_world
    assert w.client.get(f"{API}/runs").status_code == 401
    assert w.client.get(f"{API}/envs").status_code == 401
    r = w.client.get(f"{API}/runs", headers={"Authorization": "Bearer nope"})
    assert r.status_code == 401 and r.json()["code"] == "unauthorized"
    assert w.client.get(f"{API}/runs", headers={"Authorization": "Basic abc"}).status_code == 401
    alice = w.new_user("alice")
    assert w.client.get(f"{API}/runs", headers=alice).status_code == 200
    token = alice["Authorization"].split()[1]
    with w.sessions() as s:
        stored = s.scalars(select(User.token_hash).where(User.name == "alice")).one()
    assert stored and token not in stored and len(stored) == 64
    assert w.client.get(f"{API}/healthz").status_code == 200  # health needs no token


def test_another_users_run_is_404_everywhere(auth_world: World) -> None:
    w = auth_world
    alice, bob = w.new_user("alice"), w.new_user("bob")
    run = w.create_run(headers=alice)
    w.worker_summary(run["id"], 1)
    traj = w.trajectories(run["id"], headers=alice)[0]["id"]
    mark = w.client.post(f"{API}/runs/{run['id']}/iterations/1/marks", headers=alice,
                         json={"trajectory_id": traj, "start_step": 0, "end_step": 1,
                               "explanation": {"kind": "action"}}).json()
    base = f"{API}/runs/{run['id']}"
    calls = [
        ("get", base, None), ("post", f"{base}/stop", None), ("get", f"{base}/iterations", None),
        ("get", f"{base}/iterations/1", None), ("get", f"{base}/iterations/1/trajectories", None),
        ("get", f"{base}/iterations/1/marks", None), ("get", f"{base}/export", None),
        ("get", f"{base}/events?timeout=1", None),
        ("post", f"{base}/iterations/1/marks", {"trajectory_id": traj, "start_step": 0, "end_step": 1,
                                                "explanation": {"kind": "action"}}),
        ("patch", f"{base}/iterations/1/marks/{mark['id']}", {"end_step": 2}),
        ("delete", f"{base}/iterations/1/marks/{mark['id']}", None),
        ("post", f"{base}/iterations/1/submit", None),
        ("post", f"{API}/rules/validate", {"trajectory_id": traj, "rule": "COUNT(action > 0) > 1"}),
        ("post", f"{API}/rules/validate", {"run_id": run["id"], "rule": "COUNT(action > 0) > 1"}),
    ]
    for method, url, body in calls:
        kw = {"json": body} if body is not None else {}
        r = w.client.request(method.upper(), url, headers=bob, **kw)
        assert r.status_code == 404, (method, url, r.status_code, r.text)
    assert w.client.get(f"{API}/runs", headers=bob).json()["total"] == 0
    # nothing of alice's changed
    assert w.client.get(base, headers=alice).json()["status"] == "awaiting_feedback"
    assert w.client.get(f"{base}/iterations/1/marks", headers=alice).json()["items"][0]["end_step"] == 1
    assert w.queue.named("iters.apply_feedback") == []


def test_local_mode_uses_the_local_user_and_accepts_tokens(world: World) -> None:
    run = world.create_run()
    assert world.client.get(f"{API}/runs/{run['id']}").status_code == 200
    carol = world.new_user("carol")
    # a token user does not see the local user's runs
    assert world.client.get(f"{API}/runs/{run['id']}", headers=carol).status_code == 404
    assert world.client.get(f"{API}/runs", headers={"Authorization": "Bearer bad"}).status_code == 401


def test_tokens_are_only_taken_from_the_header(auth_world: World) -> None:
    """The UI streams events with fetch + header; a token in the URL (it would land in logs) is refused."""
    w = auth_world
    alice = w.new_user("alice")
    run = w.create_run(headers=alice)
    token = alice["Authorization"].split()[1]
    r = w.client.get(f"{API}/runs/{run['id']}/events", params={"timeout": 0.2}, headers=alice)
    assert r.status_code == 200 and "event: run" in r.text
    for path in ("events", ""):
        url = f"{API}/runs/{run['id']}" + (f"/{path}" if path else "")
        assert w.client.get(url, params={"timeout": 0.2, "access_token": token}).status_code == 401
