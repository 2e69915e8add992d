"""ItersClient retry rules (httpx MockTransport) and the API-JSON -> Trajectory conversion."""
from __future__ import annotations

import httpx
import numpy as np
import pytest

from iters.client.rest import ApiError, ItersClient
from iters.core.trajectory_record import trajectory_from_record


def client_with(handler) -> ItersClient:
    return ItersClient("http://x", transport=httpx.MockTransport(handler), backoff_s=0.0, retries=3)


def test_idempotent_requests_are_retried_on_503_and_connect_errors():
    calls = []

    def handler(req: httpx.Request) -> httpx.Response:
        calls.append(req.url.path)
        if len(calls) == 1:
            raise httpx.ConnectError("refused", request=req)
        if len(calls) == 2:
            return httpx.Response(503, json={"detail": "busy"})
        return httpx.Response(200, json={"id": 7, "status": "running"})

    assert client_with(handler).run(7)["id"] == 7
    assert calls == ["/api/v1/runs/7"] * 3


def test_mark_post_is_not_retried_after_the_server_saw_it():
    calls = []

    def handler(req: httpx.Request) -> httpx.Response:
        calls.append(req.method)
        return httpx.Response(503, json={"detail": "unavailable"})

    with pytest.raises(ApiError) as e:
        client_with(handler).add_mark(1, 1, 5, 0, 3, {"kind": "action"})
    assert e.value.status_code == 503 and calls == ["POST"]


def test_4xx_message_is_kept():
    def handler(req: httpx.Request) -> httpx.Response:
        return httpx.Response(409, json={"detail": "iteration 1 is not awaiting feedback", "code": "conflict"})

    with pytest.raises(ApiError, match="not awaiting feedback") as e:
        client_with(handler).submit(1, 1)
    assert e.value.status_code == 409


def test_trajectory_from_record_roundtrip():
    names = ["agent_x", "agent_y"]
    js = {"id": 3, "rank": 0,
          "steps": [{"features": {"agent_x": 1, "agent_y": 2}, "action": 1, "env_reward": 0.0,
                     "true_reward": None, "train_reward": -0.5, "frame": {"a": 1}},
                    {"features": {"agent_x": 1, "agent_y": 3}, "action": 0, "env_reward": -1.0,
                     "true_reward": -1.0, "train_reward": -1.0, "frame": None}],
          "final": {"features": {"agent_x": 2, "agent_y": 3}, "frame": None}}
    t = trajectory_from_record(js, names)
    assert t.states.shape == (3, 2) and t.states.dtype == np.float32
    assert t.states[-1].tolist() == [2.0, 3.0] and t.actions.tolist() == [1, 0]
    assert np.isnan(t.true_rewards[0]) and t.train_rewards.tolist() == [-0.5, -1.0]
    assert t.info == {"id": 3, "rank": 0} and t.length == 2


def test_delete_run_sends_delete_and_keeps_the_409_text():
    seen = []

    def handler(req: httpx.Request) -> httpx.Response:
        seen.append((req.method, req.url.path))
        if len(seen) == 1:
            return httpx.Response(204)
        return httpx.Response(409, json={"detail": "run 3 is running: stop it first", "code": "conflict"})

    client = client_with(handler)
    assert client.delete_run(3) is None
    with pytest.raises(ApiError, match="stop it first"):
        client.delete_run(3)
    assert seen[0] == ("DELETE", "/api/v1/runs/3")


def test_simulate_refuses_a_user_the_env_does_not_have():
    from iters.client.simulate import simulate_run

    def handler(req: httpx.Request) -> httpx.Response:
        if req.url.path == "/api/v1/runs/3":
            return httpx.Response(200, json={"id": 3, "env": "inventory", "l": 7, "status": "running"})
        return httpx.Response(200, json=[{"name": "inventory", "features": [{"name": "stock"}]}])

    with pytest.raises(SystemExit, match="no simulated user 'strict'.*choices: default, summary"):
        simulate_run(client_with(handler), 3, user_name="strict")
