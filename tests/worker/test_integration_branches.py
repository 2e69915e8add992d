"""Fork and revert with the real core: API (uvicorn thread) + real Redis + a real worker training each branch's
next chunk from the checkpoint it was given, while the other branches' files stay byte for byte as they were."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from iters.client.rest import ItersClient

from .harness import ApiServer, Worker, flush_redis_db, worker_env

REDIS = "redis://127.0.0.1:6379/5"
pytestmark = [pytest.mark.redis, pytest.mark.slow]
SMALL_DQN = {"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50, "buffer_size": 5000}
FAST = {"b0_episodes": 5, "eval_episodes": 5, "summary_episodes": 5}
K = 200


def digests(wd: Path) -> dict[str, str]:
    """Every file's digest; config.json names its own directory (checked apart) and is left out."""
    assert json.loads((wd / "config.json").read_text())["workdir"] == str(wd)
    return {str(p.relative_to(wd)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(wd.rglob("*")) if p.is_file() and not p.name.startswith(".") and p.name != "config.json"}


def meta(wd: Path, i: int) -> dict:
    return json.loads((wd / "ckpt" / f"iter_{i}" / "meta.json").read_text())


def mark_and_submit(c: ItersClient, run_id: int, i: int, start: int, steps: int = 4) -> None:
    traj = c.trajectories(run_id, i)[0]
    end = min(start + steps - 1, traj["length"] - 1)
    c.add_mark(run_id, i, traj["id"], start, end, {"kind": "action"})
    c.submit(run_id, i)


def test_fork_and_revert_train_on_from_their_own_copies(store, tmp_path: Path):
    db_url, _ = store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, art)
    w = Worker(worker_env(db_url, REDIS, art), "w1", tmp_path)
    try:
        with ItersClient(api.url) as c:
            run = c.create_run("gridworld", k=K, n=3, m=2, l=5, p=100, lmbda=0.1, seed=3, dqn=SMALL_DQN, **FAST,
                               rs_scale_inputs=True)
            rid = run["id"]
            c.wait_for(rid, ["awaiting_feedback"], timeout_s=240, poll_s=0.2)
            mark_and_submit(c, rid, 1, 0)
            _, it2 = c.wait_for(rid, ["awaiting_feedback"], after=1, timeout_s=240, poll_s=0.2)
            assert it2 is not None and it2["index"] == 2, w.log()[-3000:]
            parent_dir = art / f"run_{rid}"
            parent_files = digests(parent_dir)

            fork = c.request("POST", f"/runs/{rid}/fork", json={"iteration": 2})
            fid = fork["id"]
            fork_dir = art / f"run_{fid}"
            # the fork's marks at 2 (a different range) are learned by the worker, and chunk 3 trains on from the
            # copied checkpoint 2 with the R_s refitted from them
            mark_and_submit(c, fid, 2, 2)
            _, f3 = c.wait_for(fid, ["awaiting_feedback"], after=2, timeout_s=240, poll_s=0.2)
            assert f3 is not None and f3["index"] == 3, w.log()[-3000:]
            assert meta(fork_dir, 3)["start_steps"] == 2 * K and meta(fork_dir, 3)["num_timesteps"] == 3 * K
            assert meta(fork_dir, 3)["shaped"] is True
            fb = c.iteration(fid, 2)["metrics"]["feedback"]
            assert fb["marks"] == 1 and fb["buffer_size"] > c.iteration(rid, 1)["metrics"]["feedback"]["buffer_size"]
            # per mark, what the preview promised and what R_s made of it: its windows penalised below unmarked ones
            assert len(fb["matched_per_mark"]) == 1 and fb["mark_counts"][0] >= 1
            assert len(fb["rs_augmented_per_mark"]) == 1 and fb["rs_augmented_per_mark"][0] < fb["rs_unmarked_mean"]
            assert digests(parent_dir) == parent_files  # the parent's files are untouched
            assert not (parent_dir / "feedback" / "iter_2").exists()

            # revert the parent to 1: its iterations and files as they were become a branch; it trains on from 1
            c.stop(rid)
            out = c.request("POST", f"/runs/{rid}/revert", json={"iteration": 1})
            kept = out["kept"]
            assert out["run"]["status"] == "awaiting_feedback" and out["run"]["current_iteration"] == 1
            kept_dir = art / f"run_{kept['id']}"
            assert digests(kept_dir) == parent_files
            fork_files = digests(fork_dir)
            c.resume(rid)  # nothing to resume: it awaits feedback
            mark_and_submit(c, rid, 1, 3, steps=2)  # other windows than the first mark's (L = 2, not 4)
            _, r2 = c.wait_for(rid, ["awaiting_feedback"], after=1, timeout_s=240, poll_s=0.2)
            assert r2 is not None and r2["index"] == 2, w.log()[-3000:]
            assert meta(parent_dir, 2)["start_steps"] == K
            # the new chunk 2 learned from other marks than the kept one's
            assert digests(parent_dir)["feedback/iter_1/buffer.npz"] != parent_files["feedback/iter_1/buffer.npz"]
            assert digests(kept_dir) == parent_files and digests(fork_dir) == fork_files
            fam = c.request("GET", f"/runs/{fid}/branches")
            assert fam["root_id"] == rid
            assert {b["run"]["id"]: b["run"]["parent_run_id"] for b in fam["runs"]} == {
                rid: None, kept["id"]: rid, fid: kept["id"]}
    finally:
        w.stop()
        api.stop()
