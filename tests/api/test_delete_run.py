"""DELETE /runs/{id}: only finished runs, only the owner's, children by cascade, files via the worker."""
from __future__ import annotations

from datetime import timedelta

from api_support import World
from sqlalchemy import func, select, update

from iters.queue import DELETE_RUN_FILES
from iters.store import baselines as bl_repo
from iters.store import claims
from iters.store import iterations as it_repo
from iters.store.models import Baseline, Iteration, Mark, Run, TrajectoryRow, utcnow

API = "/api/v1"


def _counts(w: World, run_id: int) -> dict[str, int]:
    with w.sessions() as s:
        it_ids = select(Iteration.id).where(Iteration.run_id == run_id).scalar_subquery()
        return {
            "runs": s.scalar(select(func.count()).select_from(Run).where(Run.id == run_id)),
            "iterations": s.scalar(select(func.count()).select_from(Iteration).where(Iteration.run_id == run_id)),
            "trajectories": s.scalar(select(func.count()).select_from(TrajectoryRow)
                                     .where(TrajectoryRow.iteration_id.in_(it_ids))),
            "marks": s.scalar(select(func.count()).select_from(Mark).where(Mark.iteration_id.in_(it_ids))),
        }


def _run_with_feedback(w: World, headers: dict[str, str] | None = None) -> int:
    """A run with one iteration, two trajectories and one mark, then stopped."""
    run = w.create_run(headers=headers)
    w.worker_summary(run["id"], 1)
    traj = w.trajectories(run["id"], headers=headers)[0]["id"]
    r = w.client.post(f"{API}/runs/{run['id']}/iterations/1/marks", headers=headers or {},
                      json={"trajectory_id": traj, "start_step": 0, "end_step": 1, "explanation": {"kind": "action"}})
    assert r.status_code == 201, r.text
    assert w.client.post(f"{API}/runs/{run['id']}/stop", headers=headers or {}).status_code == 200
    return run["id"]


def test_delete_removes_the_run_and_its_rows_and_asks_the_worker_for_the_files(world: World) -> None:
    run_id = _run_with_feedback(world)
    other = world.create_run()["id"]
    world.worker_summary(other, 1)
    with world.sessions() as s:
        bl_repo.save_baseline(s, "gridworld", "h" * 64, 0, "m_env", {"env_return": -5.0})
    assert _counts(world, run_id) == {"runs": 1, "iterations": 1, "trajectories": 2, "marks": 1}

    r = world.client.delete(f"{API}/runs/{run_id}")
    assert r.status_code == 204, r.text
    assert r.content == b""
    assert world.client.get(f"{API}/runs/{run_id}").status_code == 404
    assert world.client.get(f"{API}/runs/{run_id}/iterations").status_code == 404
    assert _counts(world, run_id) == {"runs": 0, "iterations": 0, "trajectories": 0, "marks": 0}
    assert world.queue.named(DELETE_RUN_FILES) == [{"run_id": run_id}]
    # other runs and the shared baseline cache stay
    assert _counts(world, other)["trajectories"] == 2
    assert [x["id"] for x in world.client.get(f"{API}/runs").json()["items"]] == [other]
    with world.sessions() as s:
        assert s.scalar(select(func.count()).select_from(Baseline)) == 1

    # a second delete is a 404, and enqueues nothing more
    r = world.client.delete(f"{API}/runs/{run_id}")
    assert r.status_code == 404 and r.json()["code"] == "not_found"
    assert len(world.queue.named(DELETE_RUN_FILES)) == 1


def test_ids_of_deleted_runs_are_never_reused(world: World) -> None:
    """A new run must not inherit a deleted run's id (its artifact directory, cache keys, ETags)."""
    run_id = _run_with_feedback(world)
    with world.sessions() as s:
        it_id = it_repo.get_iteration(s, run_id, 1).id
    assert world.client.delete(f"{API}/runs/{run_id}").status_code == 204
    new = world.create_run()["id"]
    world.worker_summary(new, 1)
    with world.sessions() as s:
        assert new > run_id and it_repo.get_iteration(s, new, 1).id > it_id


def test_an_active_run_is_409_stop_it_first(world: World) -> None:
    queued = world.create_run()["id"]
    waiting = world.create_run()["id"]
    world.worker_summary(waiting, 1)  # awaiting_feedback
    for run_id in (queued, waiting):
        r = world.client.delete(f"{API}/runs/{run_id}")
        assert r.status_code == 409, r.text
        body = r.json()
        assert body["code"] == "conflict" and f"POST /runs/{run_id}/stop" in body["detail"]
        assert world.client.get(f"{API}/runs/{run_id}").status_code == 200
    assert world.queue.named(DELETE_RUN_FILES) == []
    assert _counts(world, waiting)["trajectories"] == 2


def test_a_stopped_run_with_a_live_worker_claim_is_409_until_the_claim_goes_stale(world: World) -> None:
    run_id = world.create_run()["id"]
    with world.sessions() as s:
        it_repo.ensure_iteration(s, run_id, 1)
        assert claims.claim_iteration(s, run_id, 1, "train", "w1", stale_after_s=60)
    assert world.client.post(f"{API}/runs/{run_id}/stop").json()["status"] == "stopped"

    r = world.client.delete(f"{API}/runs/{run_id}")
    assert r.status_code == 409, r.text
    assert "worker is still finishing" in r.json()["detail"] and "retry" in r.json()["detail"]
    assert r.headers["Retry-After"] == "5"
    assert _counts(world, run_id)["iterations"] == 1

    # the worker died: its heartbeat is older than the stale threshold (60 s)
    with world.sessions() as s:
        s.execute(update(Iteration).where(Iteration.run_id == run_id)
                  .values(heartbeat_at=utcnow() - timedelta(seconds=61), claimed_at=utcnow() - timedelta(hours=1)))
        s.commit()
    assert world.client.delete(f"{API}/runs/{run_id}").status_code == 204
    assert _counts(world, run_id)["iterations"] == 0


def test_a_released_claim_does_not_block(world: World) -> None:
    run_id = world.create_run()["id"]
    with world.sessions() as s:
        it_repo.ensure_iteration(s, run_id, 1)
        assert claims.claim_iteration(s, run_id, 1, "train", "w1", stale_after_s=60)
        assert claims.release_claim(s, run_id, 1, "w1")
    world.client.post(f"{API}/runs/{run_id}/stop")
    assert world.client.delete(f"{API}/runs/{run_id}").status_code == 204


def test_done_and_failed_runs_can_be_deleted(world: World) -> None:
    from iters.store import runs as runs_repo

    for status in ("done", "failed"):
        run_id = world.create_run()["id"]
        with world.sessions() as s:
            runs_repo.set_run_status(s, run_id, status)
        assert world.client.delete(f"{API}/runs/{run_id}").status_code == 204


def test_another_users_run_is_404_and_stays(auth_world: World) -> None:
    w = auth_world
    alice, bob = w.new_user("alice"), w.new_user("bob")
    run_id = _run_with_feedback(w, headers=alice)
    r = w.client.delete(f"{API}/runs/{run_id}", headers=bob)
    assert r.status_code == 404
    assert r.json() == w.client.get(f"{API}/runs/{run_id}", headers=bob).json()
    assert w.client.delete(f"{API}/runs/{run_id}").status_code == 401
    assert w.client.get(f"{API}/runs/{run_id}", headers=alice).status_code == 200
    assert _counts(w, run_id)["marks"] == 1 and w.queue.named(DELETE_RUN_FILES) == []
    assert w.client.delete(f"{API}/runs/{run_id}", headers=alice).status_code == 204


def test_delete_succeeds_when_the_queue_is_unreachable(world: World) -> None:
    run_id = _run_with_feedback(world)
    world.queue.fail = True
    assert world.client.delete(f"{API}/runs/{run_id}").status_code == 204
    assert world.client.get(f"{API}/runs/{run_id}").status_code == 404


def test_bad_run_ids_are_422(world: World) -> None:
    for bad in ("0", "-1", "abc", "2147483648"):
        assert world.client.delete(f"{API}/runs/{bad}").status_code == 422, bad
