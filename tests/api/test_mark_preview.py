"""POST .../marks/preview: the augmented windows a drafted mark adds and what Algorithm 1 re-counts, computed with
the worker's code on the run's stored buffer, and equal to what the worker's own pass finds."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from api_support import World

from iters.core.trajectory_record import trajectory_from_record
from iters.core.augment import augment_marks
from iters.core.buffer import FeedbackBuffer
from iters.core.encoding import WindowCodec
from iters.core.envs.registry import get_task
from iters.core.explanations import explanation_from_dict
from iters.store import iterations as it_repo

API = "/api/v1"
L_RUN = 4


@pytest.fixture
def pworld(db_url: str, tmp_path: Path) -> Iterator[World]:
    w = World(db_url, artifacts_dir=tmp_path / "artifacts")
    yield w
    w.close()


def stored_buffer(world: World, run_id: int, mark_actions: list[int]) -> FeedbackBuffer:
    """B after iteration 0: random windows, some with the marked actions, a few of them from earlier marks."""
    codec = WindowCodec(get_task("gridworld"), L_RUN)
    rng = np.random.default_rng(5)
    buf = FeedbackBuffer(codec)
    windows = codec.random_windows(300, rng.integers(1, L_RUN + 1, 300), rng)
    acts = windows[:, codec.actions_slice]
    acts[:40, :len(mark_actions)] = mark_actions
    windows[:, codec.actions_slice] = acts
    windows[:40, -1] = len(mark_actions)
    counts = np.zeros(300, np.float32)
    counts[:5] = 2.0  # earlier marks
    buf._append(windows, counts)
    path = Path(world.settings.artifacts_dir) / f"run_{run_id}" / "feedback" / "iter_0" / "buffer.npz"
    buf.save(path)
    return buf


def test_preview_shows_the_windows_and_the_recount_the_worker_makes(pworld: World) -> None:
    run = pworld.create_run(p=50, l=L_RUN)
    rid = run["id"]
    pworld.worker_summary(rid, 1)
    traj = pworld.trajectories(rid, 1)[0]
    actions = [traj["steps"][t]["action"] for t in (2, 3)]
    buf = stored_buffer(pworld, rid, actions)
    body = {"trajectory_id": traj["id"], "start_step": 2, "end_step": 3, "explanation": {"kind": "action"}}
    r = pworld.client.post(f"{API}/runs/{rid}/iterations/1/marks/preview", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["p"] == 50 and out["length"] == 2 and out["kept"] == ["action"] and out["lmbda"] == 0.1
    assert len(out["sample"]) == 6
    for w in out["sample"]:  # the marked actions kept, states drawn within the features' bounds
        assert w["length"] == 2 and [s["action"] for s in w["steps"]] == actions
        assert [s["action_name"] for s in w["steps"]] == [("forward", "turn")[a] for a in actions]
        assert all(0 <= v <= 4 and v == int(v) for s in w["steps"] for v in s["features"].values())
        assert set(w["final"]) == {"agent_x", "agent_y", "goal_x", "goal_y", "orient"}
    assert len({tuple(w["steps"][0]["features"].values()) for w in out["sample"]}) > 1  # the rest is random
    # Algorithm 1 as the worker runs it on the same buffer: the same re-count, the same M_A
    codec = WindowCodec(get_task("gridworld"), L_RUN)
    t = trajectory_from_record(traj, codec.feature_names)
    aug = augment_marks([(t, 2, 3, explanation_from_dict({"kind": "action"}))], codec, 50, np.random.default_rng(0))
    stats = buf.add_iteration(aug)
    assert out["buffer"] == {"buffer_size": 300, "matched": stats["matched_per_mark"][0],
                             "matched_marked": 5, "m_a": stats["mark_counts"][0]}
    assert out["buffer"]["matched"] >= 40 and out["buffer"]["m_a"] == 3.0
    assert len(pworld.client.get(f"{API}/runs/{rid}/iterations/1/marks").json()["items"]) == 0  # nothing stored


def test_preview_of_a_feature_mark_keeps_the_features(pworld: World) -> None:
    rid = pworld.create_run(p=20, l=L_RUN)["id"]
    pworld.worker_summary(rid, 1)
    traj = pworld.trajectories(rid, 1)[1]
    body = {"trajectory_id": traj["id"], "start_step": 0, "end_step": 2,
            "explanation": {"kind": "feature", "features": ["agent_x", "orient"]}}
    out = pworld.client.post(f"{API}/runs/{rid}/iterations/1/marks/preview", json=body).json()
    assert out["kept"] == ["agent_x", "orient"]
    for w in out["sample"]:
        for t, s in enumerate(w["steps"]):
            assert s["features"]["agent_x"] == traj["steps"][t]["features"]["agent_x"]
            assert s["features"]["orient"] == traj["steps"][t]["features"]["orient"]
        assert w["final"]["agent_x"] == traj["steps"][3]["features"]["agent_x"]
    assert out["buffer"] is None and "not readable" in out["buffer_note"]  # no run directory here


def test_preview_refuses_what_adding_the_mark_refuses(pworld: World) -> None:
    rid = pworld.create_run(l=L_RUN)["id"]
    pworld.worker_summary(rid, 1)
    tid = pworld.trajectories(rid, 1)[0]["id"]
    url = f"{API}/runs/{rid}/iterations/1/marks/preview"
    post = lambda **kw: pworld.client.post(url, json={"trajectory_id": tid, "start_step": 0, "end_step": 1,  # noqa: E731
                                                      "explanation": {"kind": "action"}, **kw})
    r = post(end_step=7)
    assert r.status_code == 422 and "at most l=4" in r.json()["detail"]
    r = post(explanation={"kind": "feature", "features": ["speed"]})
    assert r.status_code == 422 and "unknown feature" in r.json()["detail"]
    r = post(explanation={"kind": "rule", "rule": "COUNT(action == turn) >= 9"})
    assert r.status_code == 422
    r = post(trajectory_id=99999)
    assert r.status_code == 422 and "not one of iteration 1" in r.json()["detail"]
    other = pworld.new_user("other")
    assert pworld.client.post(url, json={"trajectory_id": tid, "start_step": 0, "end_step": 1,
                                         "explanation": {"kind": "action"}}, headers=other).status_code == 404
    with pworld.sessions() as s:
        it_repo.set_iteration_status(s, rid, 1, "done")
    r = post()
    assert r.status_code == 409 and "awaits feedback" in r.json()["detail"]
