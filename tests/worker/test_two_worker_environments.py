"""Two real workers started with different environments train one run's parameters identically: the
variables that once chose how a run trains (``ITERS_B0_WINDOWS``, ``ITERS_RS_FIT``...) are set two
different ways, each worker trains a copy of the same run (same parameters and seed) through the API,
and B⁽⁰⁾, every iteration's evaluation and feedback and R_s come out the same."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from iters.client.rest import ItersClient
from iters.store import iterations as its

from .harness import ApiServer, Worker, flush_redis_db, wait_until, worker_env

REDIS = "redis://127.0.0.1:6379/5"
pytestmark = [pytest.mark.redis, pytest.mark.slow]
SMALL_DQN = {"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50, "buffer_size": 5000}
# what the run says; the workers' variables below say otherwise, each in its own way
RUN = dict(k=200, n=2, m=2, l=5, p=50, lmbda=0.1, seed=7, dqn=SMALL_DQN, auto=True, b0_windows="full",
           rs_fit="incremental", rule_scope="marked", b0_episodes=4, eval_episodes=4, summary_episodes=4)
ENVIRONMENTS = {
    "wa": {"ITERS_B0_WINDOWS": "all", "ITERS_RS_FIT": "full", "ITERS_RULE_SCOPE": "window",
           "ITERS_B0_EPISODES": "9", "ITERS_EVAL_EPISODES": "11", "ITERS_SUMMARY_EPISODES": "13"},
    "wb": {"ITERS_B0_WINDOWS": "full", "ITERS_RS_FIT": "incremental", "ITERS_RULE_SCOPE": "marked",
           "ITERS_B0_EPISODES": "2", "ITERS_EVAL_EPISODES": "3", "ITERS_SUMMARY_EPISODES": "5"},
}
# what may differ between two trainings of one run: time taken, who claimed, when, the rows' ids
NOT_LEARNED = ("seconds", "_s", "time", "threads", "at", "worker", "mark_id")


def _learned(d: object) -> object:
    """``d`` without the keys that measure time or name a worker."""
    if isinstance(d, dict):
        return {k: _learned(v) for k, v in d.items() if not any(k.endswith(x) for x in NOT_LEARNED)}
    if isinstance(d, list):
        return [_learned(v) for v in d]
    return d


def _differing(a: object, b: object, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _differing(a.get(k), b.get(k), f"{where}.{k}")]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def _train_on(name: str, db_url: str, art: Path, tmp_path: Path, api: ApiServer) -> int:
    """Create the run and let worker ``name`` (alone) train it to the end; its id."""
    w = Worker(worker_env(db_url, REDIS, art, **ENVIRONMENTS[name]), name, tmp_path)
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", name=name, **RUN)["id"]
            wait_until(lambda: c.run(rid)["status"] in ("done", "failed"), 300, f"{name} to train the run",
                       workers=[w])
            assert c.run(rid)["status"] == "done", w.log()[-3000:]
        return rid
    finally:
        w.stop()


def test_two_workers_with_different_environments_train_a_run_identically(store, tmp_path: Path) -> None:
    db_url, factory = store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, art)
    try:
        ids = {name: _train_on(name, db_url, art, tmp_path, api) for name in ENVIRONMENTS}
    finally:
        api.stop()
    a, b = (art / f"run_{ids[n]}" for n in ENVIRONMENTS)
    # the run's own B⁽⁰⁾ (length-l windows of 4 episodes), not either worker's variables
    for d in (a, b):
        assert json.loads((d / "feedback" / "iter_0" / "result.json").read_text())["b0_episodes"] == 4
    with np.load(a / "feedback/iter_0/buffer.npz") as za, np.load(b / "feedback/iter_0/buffer.npz") as zb:
        assert set(np.asarray(za["windows"])[:, -1].astype(int).tolist()) == {5}
        assert np.array_equal(za["windows"], zb["windows"]) and np.array_equal(za["counts"], zb["counts"])
    with factory() as s:
        rows = {n: its.list_iterations(s, rid) for n, rid in ids.items()}
        marks = {n: [(m.trajectory.rank, m.start_step, m.end_step, m.explanation)
                     for i in (1, 2) for m in its.marks_for_iteration(s, rid, i)] for n, rid in ids.items()}
    assert [r.index for r in rows["wa"]] == [r.index for r in rows["wb"]] == [1, 2]
    for ra, rb in zip(rows["wa"], rows["wb"]):
        assert ra.metrics["episodes"] == 4  # eval_episodes of the run
        la, lb = _learned(ra.metrics), _learned(rb.metrics)
        assert la == lb, (ra.index, _differing(la, lb))
    assert marks["wa"] == marks["wb"]
    # R_s after the last feedback with marks: the same weights
    fitted = sorted(p.parent.name for p in a.glob("feedback/iter_*/rs.pt"))
    assert fitted == sorted(p.parent.name for p in b.glob("feedback/iter_*/rs.pt"))
    for it in fitted:
        wa = torch.load(a / "feedback" / it / "rs.pt", weights_only=False)["net"]
        wb = torch.load(b / "feedback" / it / "rs.pt", weights_only=False)["net"]
        assert all(torch.equal(wa[k], wb[k]) for k in wa)
