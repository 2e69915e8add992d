"""A plug-in environment end to end: examples/iters-mountaincar (installed by ``make install``) is offered by the
real API, trained by a real worker, marked over REST and learned from; a bad plug-in stops the worker at start."""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest

from iters.client.rest import ItersClient

from .harness import ROOT, VENV_BIN, ApiServer, Worker, flush_redis_db, wait_until, worker_env

REDIS = "redis://127.0.0.1:6379/12"
pytestmark = [pytest.mark.redis, pytest.mark.slow]
SMALL = {"k": 200, "n": 1, "m": 2, "l": 4, "p": 50, "lmbda": 0.5, "seed": 1, "b0_episodes": 2,
         "eval_episodes": 2, "summary_episodes": 2,
         "dqn": {"policy_kwargs": {"net_arch": [16, 16]}, "learning_starts": 50, "buffer_size": 1000}}


def test_a_plug_in_env_runs_an_iteration_with_marks_through_a_real_worker(store, tmp_path: Path) -> None:
    db_url, _ = store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, art)
    w = Worker(worker_env(db_url, REDIS, art), "wp", tmp_path)
    try:
        with ItersClient(api.url) as c:
            env = c.env("mountaincar")
            assert env["renderer"] == "table" and [f["name"] for f in env["features"]] == ["position", "velocity"]
            assert env["actions"] == ["push_left", "no_push", "push_right"] and env["has_simulated_user"]
            rid = c.create_run("mountaincar", **SMALL)["id"]
            wait_until(lambda: c.iteration(rid, 1)["status"] == "awaiting_feedback" if c.iterations(rid) else False,
                       240, "iteration 1 to await feedback", workers=[w])
            trajs = c.trajectories(rid, 1)
            assert len(trajs) == 2
            step = trajs[0]["steps"][0]
            assert set(step["features"]) == {"position", "velocity"}  # what the UI's feature table shows
            assert "rocking" in trajs[0]["metrics"]
            c.add_mark(rid, 1, trajs[0]["id"], 0, 3, {"kind": "action"})
            c.add_mark(rid, 1, trajs[1]["id"], 2, 4, {"kind": "feature", "features": ["velocity"]})
            c.submit(rid, 1)
            wait_until(lambda: c.run(rid)["status"] in ("done", "failed"), 240, "the run to finish", workers=[w])
            assert c.run(rid)["status"] == "done", w.log()[-3000:]
            fb = c.iterations(rid)[0]["metrics"]["feedback"]
            assert fb["marks"] == 2 and fb["rs_marked_mean"] < fb["rs_unmarked_mean"]
            assert "return" in c.iterations(rid)[0]["metrics"]  # the plug-in's metric, evaluated by the worker
            files = {a["name"] for a in c.request("GET", f"/runs/{rid}/iterations/1/artifacts")["items"]}
            assert {"model.zip", "reward_model.pt", "reward_model.json"} <= files
    finally:
        w.stop()
        api.stop()


def test_a_worker_with_a_bad_plug_in_stops_at_start_and_says_why(store, tmp_path: Path) -> None:
    db_url, _ = store
    env = worker_env(db_url, REDIS, tmp_path / "artifacts", ITERS_TASK_PLUGINS="no_such_plugin_module:task")
    cmd = [str(VENV_BIN / "celery"), "-A", "iters_worker.app", "worker", "--pool=solo", "-Q", "training"]
    t0 = time.monotonic()
    out = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and time.monotonic() - t0 < 120
    assert "plug-in ITERS_TASK_PLUGINS 'no_such_plugin_module:task': importing 'no_such_plugin_module' failed: " \
           "ModuleNotFoundError" in out.stdout + out.stderr
