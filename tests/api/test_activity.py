"""GET /runs/{id}/activity (phase, progress, time left, queue position) and GET /envs/{name}/speed."""
from __future__ import annotations

from api_support import World

from iters.store import claims
from iters.store import iterations as it_repo
from iters.store.models import Iteration
from iters_worker import store_ops as ops

API = "/api/v1"


def _activity(world: World, run_id: int) -> dict:
    res = world.client.get(f"{API}/runs/{run_id}/activity")
    assert res.status_code == 200, res.text
    return res.json()


def test_queue_position_phase_progress_and_time_left(world: World) -> None:
    a, b = world.create_run(), world.create_run()
    # nothing claimed yet: both wait for a worker, the older one first
    assert _activity(world, a["id"])["phase"] == "waiting"
    assert _activity(world, a["id"])["queue_position"] == 1 and _activity(world, b["id"])["queue_position"] == 2
    with world.sessions() as s:
        c = ops.claim(s, a["id"], 1, "init", "w1", stale_after_s=30, max_attempts=3)
        assert isinstance(c, ops.Claim)
    # claimed, nothing reported yet: starting; the other run is now first in line, one phase busy
    assert _activity(world, a["id"])["phase"] == "init"
    wb = _activity(world, b["id"])
    assert wb["queue_position"] == 1 and wb["busy"] == 1
    with world.sessions() as s:
        ops.set_activity(s, c, "b0", 10, 50)
        # 10 of 50 episodes in 20 s: 80 s left
        it = it_repo.get_iteration(s, a["id"], 1)
        t = dict(it.timings)
        t["activity"] = {**t["activity"], "since": "2026-01-01T00:00:00+00:00", "at": "2026-01-01T00:00:20+00:00"}
        it.timings = t
        s.commit()
    got = _activity(world, a["id"])
    assert (got["phase"], got["label"], got["done"], got["total"], got["unit"]) == ("b0", "building B⁽⁰⁾", 10, 50, "episodes")
    assert abs(got["eta_s"] - 80.0) < 1e-6 and got["iteration"] == 1
    # a later claim of the same phase reports afresh: its predecessor's figure is not shown
    with world.sessions() as s:
        s.query(Iteration).filter_by(run_id=a["id"]).update({"claimed_by": None})
        s.commit()
        c2 = ops.claim(s, a["id"], 1, "init", "w2", stale_after_s=30, max_attempts=3)
        assert isinstance(c2, ops.Claim) and c2.attempt == 2
    assert _activity(world, a["id"])["phase"] == "init"
    # the next phase's first claim (attempt 1 too) does not show the init's figure either
    with world.sessions() as s:
        ops.set_activity(s, c2, "b0", 100, 100)
        claims.release_claim(s, a["id"], 1, "w2")
        c3 = ops.claim(s, a["id"], 1, "train", "w1", stale_after_s=30, max_attempts=3)
        assert isinstance(c3, ops.Claim) and c3.attempt == 1
    assert _activity(world, a["id"])["phase"] == "train"
    with world.sessions() as s:
        ops.set_activity(s, c3, "training", 50, 600)
    assert (_activity(world, a["id"])["phase"], _activity(world, a["id"])["done"]) == ("training", 50)
    with world.sessions() as s:
        claims.release_claim(s, a["id"], 1, "w1")
        it_repo.set_iteration_status(s, a["id"], 1, "awaiting_feedback")
    assert _activity(world, a["id"])["phase"] == "awaiting_feedback"
    assert world.client.post(f"{API}/runs/{a['id']}/stop").status_code == 200
    assert _activity(world, a["id"])["phase"] == "stopped"
    assert world.client.get(f"{API}/runs/999999/activity").status_code == 404


def test_env_speed_from_finished_chunks(world: World) -> None:
    assert world.client.get(f"{API}/envs/nope/speed").status_code == 404
    empty = world.client.get(f"{API}/envs/gridworld/speed").json()
    assert empty == {"env": "gridworld", "chunks": 0, "steps_per_s": None, "iteration_overhead_s": None,
                     "feedback_s": None, "start_s": None}
    run = world.create_run(k=1000)
    with world.sessions() as s:
        for i, train_s in ((1, 4.0), (2, 6.0)):
            it_repo.ensure_iteration(s, run["id"], i)
            it_repo.record_metrics(s, run["id"], i, timings={
                "train": {"train_s": train_s, "unroll_s": 1.0, "evaluate_s": 2.0},
                "feedback": {"feedback_s": 3.0}, **({"init": {"buffer0_s": 5.0}} if i == 1 else {})})
    sp = world.client.get(f"{API}/envs/gridworld/speed").json()
    assert sp["chunks"] == 2 and sp["steps_per_s"] == 2000 / 10.0
    assert sp["iteration_overhead_s"] == 3.0 and sp["feedback_s"] == 3.0 and sp["start_s"] == 5.0
    assert world.client.get(f"{API}/envs/inventory/speed").json()["chunks"] == 0
