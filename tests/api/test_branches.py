"""Fork and revert over REST (the worker's files played by a fake run directory; the real worker trains a
fork in tests/worker/test_integration_branches.py)."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterator

import pytest
from api_support import World

from iters.core.run_branch import copy_run_dir
from iters.store import iterations as it_repo

API = "/api/v1"


@pytest.fixture
def bworld(db_url: str, tmp_path: Path) -> Iterator[World]:
    w = World(db_url, artifacts_dir=tmp_path / "artifacts")
    yield w
    w.close()


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def fake_run_dir(world: World, run_id: int, chunks: int, feedbacks: int, pruned: tuple[str, ...] = ()) -> Path:
    """The files the worker writes for ``chunks`` chunks and ``feedbacks`` feedbacks (contents name themselves)."""
    wd = Path(world.settings.artifacts_dir) / f"run_{run_id}"
    _write(wd / "config.json", json.dumps({"workdir": str(wd), "k": 100}))
    _write(wd / ".lock", "")
    _write(wd / "feedback" / "iter_0" / "buffer.npz", "B0")
    for i in range(1, chunks + 1):
        for name in ("meta.json", "model.zip", "replay_buffer.pkl"):
            _write(wd / "ckpt" / f"iter_{i}" / name, f"{name} {i}")
        _write(wd / "summary" / f"iter_{i}.pkl", f"summary {i}")
        _write(wd / "eval" / f"iter_{i}.json", f"eval {i}")
    for i in range(1, feedbacks + 1):
        for name in ("buffer.npz", "rs.pt", "result.json"):
            _write(wd / "feedback" / f"iter_{i}" / name, f"{name} {i}")
    for rel in pruned:
        (wd / rel).unlink()
    return wd


def run_with_history(world: World, done: int, awaiting: bool = True) -> int:
    """A run whose iterations 1..done had feedback (one mark each), and ``done + 1`` awaits it."""
    run = world.create_run(n=5)
    rid = run["id"]
    for i in range(1, done + 1):
        world.worker_summary(rid, i)
        tid = world.trajectories(rid, i)[0]["id"]
        r = world.client.post(f"{API}/runs/{rid}/iterations/{i}/marks",
                              json={"trajectory_id": tid, "start_step": 0, "end_step": 1,
                                    "explanation": {"kind": "action"}})
        assert r.status_code == 201, r.text
        with world.sessions() as s:
            it_repo.set_trajectory_shaping(s, rid, i, 0, [-0.5] * 10)
            it_repo.record_metrics(s, rid, i, {"feedback": {"marks": 1}})
            it_repo.set_mark_status(s, [r.json()["id"]], "applied")
            it_repo.set_iteration_status(s, rid, i, "done")
    if awaiting:
        world.worker_summary(rid, done + 1)
    fake_run_dir(world, rid, chunks=done + int(awaiting), feedbacks=done)
    return rid


def test_fork_copies_the_history_up_to_the_iteration_and_leaves_the_parent(bworld: World) -> None:
    rid = run_with_history(bworld, done=2)  # iterations 1, 2 done; 3 awaits feedback
    r = bworld.client.post(f"{API}/runs/{rid}/fork", json={"iteration": 2})
    assert r.status_code == 201, r.text
    fork = r.json()
    assert (fork["parent_run_id"], fork["forked_from_iteration"], fork["branch_kind"]) == (rid, 2, "fork")
    assert fork["status"] == "awaiting_feedback" and fork["current_iteration"] == 2 and not fork["auto"]
    assert fork["params"] == bworld.client.get(f"{API}/runs/{rid}").json()["params"]
    its = bworld.client.get(f"{API}/runs/{fork['id']}/iterations").json()["items"]
    assert [(i["index"], i["status"], i["n_marks"]) for i in its] == [(1, "done", 1), (2, "awaiting_feedback", 0)]
    assert "feedback" in its[0]["metrics"] and "feedback" not in its[1]["metrics"]
    assert its[1]["metrics"]["env_return"] == -10.0
    # the summary to mark again: the parent's, without what the parent's feedback at 2 made of it
    parent2, fork2 = bworld.trajectories(rid, 2), bworld.trajectories(fork["id"], 2)
    assert [t["steps"][3]["features"] for t in fork2] == [t["steps"][3]["features"] for t in parent2]
    assert parent2[0]["steps"][0]["shaping"] == -0.5 and fork2[0]["steps"][0].get("shaping") is None
    # the fork's own marks on iteration 2, and the parent's unchanged
    tid = fork2[0]["id"]
    r = bworld.client.post(f"{API}/runs/{fork['id']}/iterations/2/marks",
                           json={"trajectory_id": tid, "start_step": 2, "end_step": 3, "explanation": {"kind": "action"}})
    assert r.status_code == 201, r.text
    assert len(bworld.client.get(f"{API}/runs/{rid}/iterations/2/marks").json()["items"]) == 1
    parent = bworld.client.get(f"{API}/runs/{rid}").json()
    assert parent["status"] == "awaiting_feedback" and parent["current_iteration"] == 3
    # files: up to chunk 2 with the feedback of 1, linked; nothing of 2's feedback or of chunk 3
    src = Path(bworld.settings.artifacts_dir) / f"run_{rid}"
    dst = Path(bworld.settings.artifacts_dir) / f"run_{fork['id']}"
    files = sorted(str(p.relative_to(dst)) for p in dst.rglob("*") if p.is_file())
    assert files == sorted(["config.json", "feedback/iter_0/buffer.npz", *[f"feedback/iter_1/{n}" for n in
                            ("buffer.npz", "rs.pt", "result.json")], *[f"ckpt/iter_{i}/{n}" for i in (1, 2) for n in
                            ("meta.json", "model.zip", "replay_buffer.pkl")], "summary/iter_1.pkl", "summary/iter_2.pkl",
                            "eval/iter_1.json", "eval/iter_2.json"])
    assert json.loads((dst / "config.json").read_text())["workdir"] == str(dst)
    assert (dst / "ckpt/iter_2/model.zip").read_text() == "model.zip 2"
    # a branch replacing a file (as every writer does: new file + os.replace) leaves the other's alone
    tmp = dst / "ckpt/iter_2/.model.zip.tmp"
    tmp.write_text("the fork's")
    os.replace(tmp, dst / "ckpt/iter_2/model.zip")
    assert (src / "ckpt/iter_2/model.zip").read_text() == "model.zip 2"


def test_fork_of_an_iteration_awaiting_feedback(bworld: World) -> None:
    rid = run_with_history(bworld, done=1)
    r = bworld.client.post(f"{API}/runs/{rid}/fork", json={"iteration": 2})
    assert r.status_code == 201, r.text
    its = bworld.client.get(f"{API}/runs/{r.json()['id']}/iterations").json()["items"]
    assert [(i["index"], i["status"]) for i in its] == [(1, "done"), (2, "awaiting_feedback")]


def test_fork_refusals_say_what_to_do(bworld: World) -> None:
    rid = run_with_history(bworld, done=3)  # 1..3 done, 4 awaits; the worker pruned what it no longer needs
    wd = Path(bworld.settings.artifacts_dir) / f"run_{rid}"
    (wd / "ckpt/iter_1/replay_buffer.pkl").unlink()
    (wd / "feedback/iter_1/buffer.npz").unlink()
    post = lambda body, run=rid: bworld.client.post(f"{API}/runs/{run}/fork", json=body)  # noqa: E731
    r = post({"iteration": 1})
    assert r.status_code == 409 and "replay buffer was pruned" in r.json()["detail"]
    r = post({"iteration": 2})
    assert r.status_code == 409 and "feedback buffer from before iteration 2" in r.json()["detail"]
    r = post({"iteration": 9})
    assert r.status_code == 409 and "has no iteration 9" in r.json()["detail"]
    with bworld.sessions() as s:
        it_repo.ensure_iteration(s, rid, 5)  # training
    r = post({"iteration": 5})
    assert r.status_code == 409 and "iteration 5 is training" in r.json()["detail"]
    for body in ({"iteration": 0}, {"iteration": "2"}, {}, {"iteration": 2, "extra": 1}):
        assert post(body).status_code == 422, body
    assert post({"iteration": 2}, run=999).status_code == 404
    other = bworld.new_user("other")
    assert bworld.client.post(f"{API}/runs/{rid}/fork", json={"iteration": 3}, headers=other).status_code == 404
    assert post({"iteration": 3}).status_code == 201  # its files are all there
    assert len(bworld.client.get(f"{API}/runs").json()["items"]) == 2  # no half-made fork left by the 409s


def test_revert_keeps_the_later_iterations_as_a_branch(bworld: World) -> None:
    rid = run_with_history(bworld, done=2)  # 1, 2 done; 3 awaits
    src = Path(bworld.settings.artifacts_dir) / f"run_{rid}"
    before = {str(p.relative_to(src)): p.read_text() for p in src.rglob("*") if p.is_file()}
    fork = bworld.client.post(f"{API}/runs/{rid}/fork", json={"iteration": 3}).json()  # follows the kept history
    early = bworld.client.post(f"{API}/runs/{rid}/fork", json={"iteration": 1}).json()  # shared by both
    bworld.client.post(f"{API}/runs/{rid}/stop")
    r = bworld.client.post(f"{API}/runs/{rid}/revert", json={"iteration": 2})
    assert r.status_code == 200, r.text
    run, kept = r.json()["run"], r.json()["kept"]
    assert run["id"] == rid and run["status"] == "awaiting_feedback" and run["current_iteration"] == 2
    assert (kept["parent_run_id"], kept["forked_from_iteration"], kept["branch_kind"]) == (rid, 2, "revert")
    assert kept["status"] == "stopped" and kept["current_iteration"] == 3
    its = bworld.client.get(f"{API}/runs/{rid}/iterations").json()["items"]
    assert [(i["index"], i["status"], i["n_marks"]) for i in its] == [(1, "done", 1), (2, "awaiting_feedback", 0)]
    kept_its = bworld.client.get(f"{API}/runs/{kept['id']}/iterations").json()["items"]
    assert [(i["index"], i["status"], i["n_marks"]) for i in kept_its] == [(1, "done", 1), (2, "done", 1),
                                                                           (3, "awaiting_feedback", 0)]
    # the kept branch has every file the run had; the run has its state at 2 (no feedback of 2, no chunk 3)
    dst = Path(bworld.settings.artifacts_dir) / f"run_{kept['id']}"
    kept_files = {str(p.relative_to(dst)): p.read_text() for p in dst.rglob("*") if p.is_file()}
    assert json.loads(kept_files.pop("config.json"))["workdir"] == str(dst)
    assert json.loads((src / "config.json").read_text())["workdir"] == str(src)
    assert kept_files == {k: v for k, v in before.items() if k != "config.json"}
    assert (src / "ckpt/iter_2/model.zip").exists() and not (src / "ckpt/iter_3").exists()
    assert not (src / "feedback/iter_2").exists()
    # the family: the fork at 3 shares the kept history, the fork at 1 both
    fam = bworld.client.get(f"{API}/runs/{rid}/branches").json()
    parents = {b["run"]["id"]: b["run"]["parent_run_id"] for b in fam["runs"]}
    assert fam["root_id"] == rid
    assert parents == {rid: None, kept["id"]: rid, fork["id"]: kept["id"], early["id"]: rid}
    assert bworld.client.get(f"{API}/runs/{fork['id']}/branches").json()["root_id"] == rid
    # nothing to revert any more at 2; a run in progress must be stopped first
    r = bworld.client.post(f"{API}/runs/{rid}/revert", json={"iteration": 2})
    assert r.status_code == 409 and "already awaits feedback on iteration 2" in r.json()["detail"]
    with bworld.sessions() as s:
        it_repo.begin_feedback(s, rid, 2)  # submitted: running
    r = bworld.client.post(f"{API}/runs/{rid}/revert", json={"iteration": 1})
    assert r.status_code == 409 and "stop it first" in r.json()["detail"]


def test_a_stale_task_for_a_reverted_iteration_claims_nothing(bworld: World) -> None:
    from iters_worker import store_ops as ops

    rid = run_with_history(bworld, done=2)
    bworld.client.post(f"{API}/runs/{rid}/stop")
    assert bworld.client.post(f"{API}/runs/{rid}/revert", json={"iteration": 1}).status_code == 200
    with bworld.sessions() as s:
        for index, phase in ((3, "train"), (2, "feedback"), (2, "train")):
            refused = ops.claim(s, rid, index, phase, "late", stale_after_s=60, max_attempts=3)
            assert isinstance(refused, ops.ClaimRefused), (index, phase)
        assert [it.index for it in it_repo.list_iterations(s, rid)] == [1]  # no row made for it


def test_copy_run_dir_refuses_a_non_empty_target(tmp_path: Path) -> None:
    world_dir = tmp_path / "a"
    for rel in ("ckpt/iter_1/meta.json", "ckpt/iter_1/model.zip", "ckpt/iter_1/replay_buffer.pkl",
                "feedback/iter_0/buffer.npz", "summary/iter_1.pkl"):
        _write(world_dir / rel, rel)
    _write(tmp_path / "b" / "x", "")
    with pytest.raises(FileExistsError):
        copy_run_dir(world_dir, tmp_path / "b", 1)
    assert sorted(map(str, copy_run_dir(world_dir, tmp_path / "c", 1))) == sorted(
        ["ckpt/iter_1/meta.json", "ckpt/iter_1/model.zip", "ckpt/iter_1/replay_buffer.pkl",
         "feedback/iter_0/buffer.npz", "summary/iter_1.pkl"])


def test_deleting_the_parent_leaves_the_fork_its_rows_and_files(bworld: World) -> None:
    from iters_worker.pipeline import remove_run_files

    rid = run_with_history(bworld, done=1)
    fork = bworld.client.post(f"{API}/runs/{rid}/fork", json={"iteration": 2}).json()
    bworld.client.post(f"{API}/runs/{rid}/stop")
    assert bworld.client.delete(f"{API}/runs/{rid}").status_code == 204
    assert remove_run_files(bworld.settings, rid, bworld.sessions)  # what the worker does after the delete
    after = bworld.client.get(f"{API}/runs/{fork['id']}").json()
    assert after["parent_run_id"] is None and after["forked_from_iteration"] == 2
    dst = Path(bworld.settings.artifacts_dir) / f"run_{fork['id']}"
    assert (dst / "ckpt/iter_2/model.zip").read_text() == "model.zip 2"
    assert (dst / "feedback/iter_1/buffer.npz").read_text() == "buffer.npz 1"
    fam = bworld.client.get(f"{API}/runs/{fork['id']}/branches").json()
    assert [b["run"]["id"] for b in fam["runs"]] == [fork["id"]]
