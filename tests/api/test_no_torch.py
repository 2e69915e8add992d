"""The API process never imports torch, stable_baselines3 or highway_env."""
from __future__ import annotations

import subprocess
import sys
import textwrap


def test_api_process_imports_no_training_stack(tmp_path) -> None:
    code = textwrap.dedent(f"""
        import sys
        from fastapi.testclient import TestClient
        from iters.api.app import create_app
        from iters.settings import Settings
        from iters.store.migrate import upgrade_db
        url = "sqlite:///{tmp_path / 'nt.db'}"
        upgrade_db(url)

        class Q:
            def enqueue(self, task, **kw): pass

        c = TestClient(create_app(Settings(database_url=url), Q()))
        assert c.get("/api/v1/envs").status_code == 200
        run = c.post("/api/v1/runs", json={{"env": "highway", "k": 10}}).json()
        c.post("/api/v1/rules/validate", json={{"env": "highway", "rule": "COUNT(y != prev(y)) > 2"}})
        c.get(f"/api/v1/runs/{{run['id']}}/export")
        # send-time checks: env kwargs build the env, a rule mark is checked by the augmentation's code
        assert c.post("/api/v1/runs", json={{"env": "inventory", "env_kwargs": {{"demand_mean": 20.0}}}}).status_code == 201
        from iters.api.checks import rule_mark_problem
        from iters.core.envs.registry import get_task
        steps = [{{"features": {{"stock": 5.0}}, "action": a}} for a in (1, 0, 1)]
        assert "does not hold" in rule_mark_problem(get_task("inventory"), 7, 1, steps, {{"features": {{"stock": 5.0}}}},
                                                    0, 2, "COUNT(action > 0) > 2")
        # a mark's augmentation preview and a fork run the core's numpy code in the API
        import numpy as np
        from iters.core.spec import Trajectory
        from iters.store import iterations as its
        from iters.store.db import make_engine, make_session_factory
        inv = c.post("/api/v1/runs", json={{"env": "inventory", "l": 3}}).json()
        T = 5
        traj = Trajectory(states=np.full((T + 1, 1), 5.0, np.float32), actions=np.ones(T, np.int64),
                          env_rewards=np.zeros(T), true_rewards=np.zeros(T), train_rewards=np.zeros(T),
                          frames=[{{}}] * (T + 1))
        with make_session_factory(make_engine(url))() as s:
            its.ensure_iteration(s, inv["id"], 1)
            its.save_summary(s, inv["id"], 1, [traj])
            its.set_iteration_status(s, inv["id"], 1, "awaiting_feedback")
        tid = c.get(f"/api/v1/runs/{{inv['id']}}/iterations/1/trajectories").json()["items"][0]["id"]
        r = c.post(f"/api/v1/runs/{{inv['id']}}/iterations/1/marks/preview",
                   json={{"trajectory_id": tid, "start_step": 0, "end_step": 2, "explanation": {{"kind": "action"}}}})
        assert r.status_code == 200 and r.json()["sample"], r.text
        assert c.post(f"/api/v1/runs/{{inv['id']}}/fork", json={{"iteration": 1}}).status_code == 409  # no files
        bad = [m for m in ("torch", "stable_baselines3", "highway_env") if m in sys.modules]
        print("LOADED", bad)
        sys.exit(1 if bad else 0)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "LOADED []" in out.stdout
