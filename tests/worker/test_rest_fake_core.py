"""REST client + API + Redis + a real worker process, with fake core steps (fast wiring check)."""
from __future__ import annotations

from pathlib import Path

import pytest

from iters.client.rest import ItersClient
from iters.client.simulate import simulate_run

from .harness import ApiServer, Worker, flush_redis_db, wait_until, worker_env

REDIS = "redis://127.0.0.1:6379/5"
pytestmark = pytest.mark.redis


def test_simulate_over_rest_with_fake_core(store, tmp_path: Path):
    db_url, _ = store
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, tmp_path / "artifacts")
    w = Worker(worker_env(db_url, REDIS, tmp_path / "artifacts", ITERS_STEPS="fakes:FakeSteps"), "fake", tmp_path)
    try:
        with ItersClient(api.url) as c:
            run = c.create_run("gridworld", k=300, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0)
            res = simulate_run(c, run["id"], timeout_s=60, poll_s=0.2)
            assert res.final_status == "done" and res.iterations == [1, 2]
            assert res.marks_posted == {1: 1, 2: 1}
            its = c.iterations(run["id"])
            assert [it["status"] for it in its] == ["done", "done"]
            marks = c.marks(run["id"], 1)
            assert len(marks) == 1 and marks[0]["explanation"] == {"kind": "action"}
    finally:
        w.stop()
        api.stop()


def test_celery_retry_records_reason_then_succeeds(store, tmp_path: Path):
    """A failing chunk is retried by Celery (max 3 attempts in all), the reason stays recorded."""
    db_url, factory = store
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, tmp_path / "artifacts")
    env = worker_env(db_url, REDIS, tmp_path / "artifacts", ITERS_STEPS="fakes:FakeSteps",
                     FAKE_FAIL="train:2", ITERS_RETRY_COUNTDOWN_S="0.2")
    w = Worker(env, "flaky", tmp_path)
    try:
        with ItersClient(api.url) as c:
            run = c.create_run("gridworld", k=300, n=1, m=3, l=5, p=50, lmbda=0.1, seed=0)
            _, it = c.wait_for(run["id"], ["awaiting_feedback", "failed"], timeout_s=60, poll_s=0.2)
            assert it is not None and it["status"] == "awaiting_feedback", w.log()[-3000:]
            assert "train attempt 2" in it["last_error"] and "injected train failure" in it["last_error"]
            claims = [x for x in it["claims"] if x["phase"] == "train"]
            assert [x["attempt"] for x in claims] == [1, 2, 3]
    finally:
        w.stop()
        api.stop()


def test_retries_capped_run_fails(store, tmp_path: Path):
    db_url, factory = store
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, tmp_path / "artifacts")
    env = worker_env(db_url, REDIS, tmp_path / "artifacts", ITERS_STEPS="fakes:FakeSteps",
                     FAKE_FAIL="train:99", ITERS_RETRY_COUNTDOWN_S="0.2")
    w = Worker(env, "broken", tmp_path)
    try:
        with ItersClient(api.url) as c:
            run = c.create_run("gridworld", k=300, n=1, m=3, l=5, p=50, lmbda=0.1, seed=0)
            wait_until(lambda: c.run(run["id"])["status"] == "failed", 60, "the run to fail", workers=[w])
            it = c.iteration(run["id"], 1)
            assert it["status"] == "failed" and "train attempt 3" in it["last_error"]
            assert "injected train failure" in c.run(run["id"])["error"]
    finally:
        w.stop()
        api.stop()


def test_stop_over_rest_ends_training_at_next_safe_point(store, tmp_path: Path):
    db_url, factory = store
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, tmp_path / "artifacts")
    env = worker_env(db_url, REDIS, tmp_path / "artifacts", ITERS_STEPS="fakes:FakeSteps", FAKE_TRAIN_S="20")
    w = Worker(env, "stopper", tmp_path)
    try:
        with ItersClient(api.url) as c:
            run = c.create_run("gridworld", k=3000, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0)
            wait_until(lambda: c.iterations(run["id"]) and c.iteration(run["id"], 1)["steps_done"] > 0,
                       30, "training to start", workers=[w])
            assert c.stop(run["id"])["status"] == "stopped"
            wait_until(lambda: "ended early" in w.log(), 15, "the worker to end the chunk", workers=[w])
            it = c.iteration(run["id"], 1)
            assert it["status"] == "training" and "stopped" in (it["last_error"] or "")
            assert it["steps_done"] < 3000 and c.run(run["id"])["status"] == "stopped"
    finally:
        w.stop()
        api.stop()


def test_iters_simulate_command(store, tmp_path: Path):
    import subprocess

    from .harness import VENV_BIN

    db_url, _ = store
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, tmp_path / "artifacts")
    w = Worker(worker_env(db_url, REDIS, tmp_path / "artifacts", ITERS_STEPS="fakes:FakeSteps"), "cli", tmp_path)
    try:
        with ItersClient(api.url) as c:
            run = c.create_run("gridworld", k=300, n=2, m=3, l=5, p=50, lmbda=0.1, seed=0)
        out = subprocess.run([str(VENV_BIN / "iters"), "simulate", "--api", api.url, "--run", str(run["id"]),
                              "--timeout", "60"], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-2000:]
        assert f"run {run['id']}: done; iterations [1, 2]; marks 2" in out.stdout
    finally:
        w.stop()
        api.stop()


def test_readme_snippet_runs(store, tmp_path: Path, capsys):
    """The Python example of docs/scripted-feedback.md works as written (budget and URL swapped)."""
    import re

    from .harness import ROOT

    text = (ROOT / "docs" / "scripted-feedback.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    db_url, _ = store
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, tmp_path / "artifacts")
    w = Worker(worker_env(db_url, REDIS, tmp_path / "artifacts", ITERS_STEPS="fakes:FakeSteps"), "doc", tmp_path)
    try:
        code = code.replace("http://127.0.0.1:8000", api.url).replace("k=20000, n=50", "k=300, n=2")
        code = code.replace("p=10000", "p=50")
        exec(compile(code, "scripted-feedback.md", "exec"), {})
        assert capsys.readouterr().out.startswith("done")
    finally:
        w.stop()
        api.stop()
