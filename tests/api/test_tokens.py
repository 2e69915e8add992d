"""Token revocation is immediate: a rotated or deleted token stops working on the next request, also
while it is in the API's token cache, and a deleted user's token is a 401 (never a database error)."""
from __future__ import annotations

from api_support import World
from sqlalchemy import delete, select

from iters.store import users as users_repo
from iters.store.models import User

API = "/api/v1"


def _token(headers: dict[str, str]) -> str:
    return headers["Authorization"].split()[1]


def test_a_rotated_token_stops_working_at_once(auth_world: World) -> None:
    w = auth_world
    alice = w.new_user("alice")
    run = w.create_run(headers=alice)
    assert w.client.get(f"{API}/runs", headers=alice).status_code == 200  # cached now
    with w.sessions() as s:
        user = s.scalars(select(User).where(User.name == "alice")).one()
        new = users_repo.rotate_token(s, user, w.settings.secret_key)
        s.commit()
    for method, url, body in [("get", f"{API}/runs", None), ("get", f"{API}/runs/{run['id']}", None),
                              ("get", f"{API}/envs", None),
                              ("post", f"{API}/rules/validate", {"env": "gridworld", "rule": "COUNT(action > 0) > 1"}),
                              ("post", f"{API}/runs", {"env": "gridworld", "k": 100}),
                              ("get", f"{API}/runs/{run['id']}/events?timeout=1", None)]:
        r = w.client.request(method, url, headers=alice, json=body)
        assert r.status_code == 401, (method, url, r.status_code, r.text)
        assert r.json()["code"] == "unauthorized" and r.headers.get("www-authenticate") == "Bearer"
    fresh = {"Authorization": f"Bearer {new}"}
    assert w.client.get(f"{API}/runs/{run['id']}", headers=fresh).status_code == 200
    with w.sessions() as s:
        assert len(s.scalars(select(User)).all()) == 1


def test_a_deleted_users_cached_token_is_401_on_every_route(auth_world: World) -> None:
    w = auth_world
    bob = w.new_user("bob")
    assert w.client.get(f"{API}/runs", headers=bob).status_code == 200  # cached now
    with w.sessions() as s:
        s.execute(delete(User).where(User.name == "bob"))
        s.commit()
    r = w.client.post(f"{API}/runs", headers=bob, json={"env": "gridworld", "k": 100})
    assert r.status_code == 401, r.text
    assert r.json()["code"] == "unauthorized" and "token" in r.json()["detail"]
    assert w.client.get(f"{API}/runs", headers=bob).status_code == 401
    assert w.client.get(f"{API}/envs", headers=bob).status_code == 401
    assert w.queue.calls == []


def test_a_token_that_cannot_be_confirmed_is_a_503_not_a_crash(auth_world: World, monkeypatch) -> None:
    from sqlalchemy.exc import OperationalError

    from iters.api import deps

    w = auth_world
    alice = w.new_user("alice")
    assert w.client.get(f"{API}/envs", headers=alice).status_code == 200  # cached now

    def database_down(_state) -> None:
        raise OperationalError("SELECT 1", {}, Exception("connection refused"))

    monkeypatch.setattr(deps, "_verify_pending", database_down)
    r = w.client.get(f"{API}/envs", headers=alice)  # a route without a session of its own
    assert r.status_code == 503 and r.json()["code"] == "db_unavailable", r.text
    assert r.headers.get("retry-after") == "1" and "refused" not in r.text
