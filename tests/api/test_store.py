"""Store: migrations match the models, the worker's claim is atomic, summaries are idempotent."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory
from api_support import World
from sqlalchemy import text

from iters.core.spec import Trajectory
from iters.store import baselines as bl_repo
from iters.store import claims
from iters.store import iterations as it_repo
from iters.store.db import make_engine, make_session_factory
from iters.store.migrate import alembic_config
from iters.store.models import Base, Iteration

API = "/api/v1"


def test_migrations_match_the_models(db_url: str) -> None:
    engine = make_engine(db_url)
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    engine.dispose()
    assert diff == []


def test_iters_migrate_works_from_any_directory(tmp_path: Path) -> None:
    db = tmp_path / "sub" / "m.db"
    env = {**os.environ, "ITERS_DATABASE_URL": f"sqlite:///{db}"}
    out = subprocess.run([sys.executable, "-c", "from iters.store.migrate import upgrade_db; import os; "
                          "upgrade_db(os.environ['ITERS_DATABASE_URL'])"],
                         cwd="/", env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    engine = make_engine(f"sqlite:///{db}")
    with engine.connect() as c:
        head = ScriptDirectory.from_config(alembic_config(f"sqlite:///{db}")).get_current_head()
        assert head and c.execute(text("SELECT version_num FROM alembic_version")).scalar() == head
        assert c.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert c.execute(text("PRAGMA foreign_keys")).scalar() == 1
    engine.dispose()


def test_claim_is_exclusive_under_concurrency_and_stale_claims_are_taken_over(world: World) -> None:
    run = world.create_run()
    with world.sessions() as s:
        it_repo.ensure_iteration(s, run["id"], 1)
    wins: list[str] = []
    barrier = threading.Barrier(6)

    def claim(worker: str) -> None:
        factory = make_session_factory(world.engine)
        barrier.wait()
        with factory() as s:
            if claims.claim_iteration(s, run["id"], 1, "train", worker, stale_after_s=60):
                wins.append(worker)

    threads = [threading.Thread(target=claim, args=(f"w{i}",)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(wins) == 1
    holder = wins[0]
    with world.sessions() as s:
        assert claims.claim_iteration(s, run["id"], 1, "train", holder)  # a redelivery to the holder resumes
        assert not claims.claim_iteration(s, run["id"], 1, "train", "other", stale_after_s=60)
        assert it_repo.set_progress(s, run["id"], 1, 0.3, 30, worker_id=holder)
        assert not it_repo.set_progress(s, run["id"], 1, 0.9, 90, worker_id="other")
        # the holder dies: its heartbeat gets old, another worker takes over
        assert claims.claim_iteration(s, run["id"], 1, "train", "other", stale_after_s=0)
        assert not claims.heartbeat(s, run["id"], 1, holder)
        assert claims.heartbeat(s, run["id"], 1, "other")
        it = s.get(Iteration, it_repo.get_iteration(s, run["id"], 1).id)
        s.refresh(it)
        assert it.claimed_by == "other" and it.attempts == 3 and it.progress == 0.3
        # the feedback phase needs status shaping; training status refuses it
        assert not claims.claim_iteration(s, run["id"], 1, "feedback", "other")
        assert claims.release_claim(s, run["id"], 1, "other")
        # a stopped run cannot be claimed
        world.client.post(f"{API}/runs/{run['id']}/stop")
        assert not claims.claim_iteration(s, run["id"], 1, "train", "late")


def test_save_summary_is_idempotent_and_keeps_marks(world: World) -> None:
    run = world.create_run()
    world.worker_summary(run["id"], 1, m=3, T=6)
    trajs = world.trajectories(run["id"])
    mark = world.client.post(f"{API}/runs/{run['id']}/iterations/1/marks", json={
        "trajectory_id": trajs[0]["id"], "start_step": 0, "end_step": 1, "explanation": {"kind": "action"}})
    assert mark.status_code == 201
    states = np.zeros((5, 5), np.float32)
    t = Trajectory(states=states, actions=np.ones(4, np.int64), env_rewards=np.zeros(4),
                   true_rewards=np.full(4, np.nan), train_rewards=np.zeros(4))
    with world.sessions() as s:  # a redelivered summary task saves again (2 trajectories now)
        it_repo.save_summary(s, run["id"], 1, [t, t])
    again = world.trajectories(run["id"])
    assert [x["id"] for x in again] == [trajs[0]["id"], trajs[1]["id"]]
    assert again[0]["length"] == 4 and again[0]["true_return"] is None and again[0]["steps"][0]["true_reward"] is None
    assert world.client.get(f"{API}/runs/{run['id']}/iterations/1/marks").json()["total"] == 1
    with world.sessions() as s:  # R_s shaping per step shows up in the API (cache invalidated)
        assert it_repo.set_trajectory_shaping(s, run["id"], 1, 0, [-0.5, -0.25, 0.0, float("nan")])
    steps = world.trajectories(run["id"])[0]["steps"]
    assert [st["shaping"] for st in steps] == [-0.5, -0.25, 0.0, None]


def test_metrics_status_and_baselines(world: World) -> None:
    run = world.create_run()
    with world.sessions() as s:
        it_repo.set_iteration_status(s, run["id"], 1, "training")
        it_repo.record_metrics(s, run["id"], 1, {"env_return": np.float32(-3.5), "rs": {"loss": 0.1}},
                               timings={"train_s": 1.5})
        it_repo.record_metrics(s, run["id"], 1, {"marks": 2})
        it_repo.set_iteration_status(s, run["id"], 1, "failed", error="boom")
        h = bl_repo.config_hash({"env": "gridworld", "k": 100})
        bl_repo.save_baseline(s, "gridworld", h, 0, "m_env", {"env_return": -51.0})
        bl_repo.save_baseline(s, "gridworld", h, 0, "m_env", {"env_return": -50.0})
        assert bl_repo.get_baseline(s, "gridworld", h, 0, "m_env").metrics == {"env_return": -50.0}
        assert len(bl_repo.baselines_for_env(s, "gridworld")) == 1
    it = world.client.get(f"{API}/runs/{run['id']}/iterations/1").json()
    assert it["metrics"] == {"env_return": -3.5, "rs": {"loss": 0.1}, "marks": 2}
    assert it["timings"] == {"train_s": 1.5} and it["status"] == "failed" and it["last_error"] == "boom"
    r = world.client.get(f"{API}/runs/{run['id']}").json()
    assert r["status"] == "failed" and r["error"] == "boom" and r["current_iteration"] == 1


def test_migration_0004_keeps_runs_and_sqlite_autoincrement(sqlite_world: World, sqlite_url: str) -> None:
    """Down to 0003 drops runs.simulated_user, up again gives old runs the default user; rows and
    AUTOINCREMENT survive the table rebuild."""
    from iters.store.migrate import downgrade_db, upgrade_db

    run = sqlite_world.create_run(env="inventory", auto=True, simulated_user="summary", k=100, n=1, l=7)
    sqlite_world.engine.dispose()
    downgrade_db(sqlite_url, "0003")
    upgrade_db(sqlite_url)
    engine = make_engine(sqlite_url)
    with engine.connect() as c:
        assert c.execute(text("SELECT id, env, auto, simulated_user FROM runs")).all() == \
            [(run["id"], "inventory", 1, "default")]
        ddl = c.execute(text("SELECT sql FROM sqlite_master WHERE name = 'runs'")).scalar()
        assert "AUTOINCREMENT" in ddl.upper()
    engine.dispose()


def test_migration_0007_gives_existing_runs_the_parameters_they_ran_with(sqlite_world: World,
                                                                        sqlite_url: str) -> None:
    """Down to 0006 drops runs.params; up again fills it from the run's columns and what the worker used
    before runs held their parameters (full R_s refit on raw inputs, B⁽⁰⁾ of every length, 100/50
    evaluation/summary episodes) with the environment's rule scope and B⁽⁰⁾ episodes; the API reads them back."""
    import json

    from iters.core.params import RunParams
    from iters.store.migrate import downgrade_db, upgrade_db

    inv = sqlite_world.create_run(env="inventory", k=100, n=1, l=7, seed=3, b0_windows="full", rs_fit="incremental")
    grid = sqlite_world.create_run(env="gridworld", k=200, n=2, dqn={"learning_rate": 1e-3})
    assert inv["params"]["b0_windows"] == "full" and inv["params"]["rs_fit"] == "incremental"
    sqlite_world.engine.dispose()
    downgrade_db(sqlite_url, "0006")
    engine = make_engine(sqlite_url)
    with engine.connect() as c:
        cols = [r[1] for r in c.execute(text("PRAGMA table_info(runs)")).all()]
    engine.dispose()
    assert "params" not in cols
    upgrade_db(sqlite_url)
    engine = make_engine(sqlite_url)
    with engine.connect() as c:
        stored = {rid: json.loads(p) for rid, p in c.execute(text("SELECT id, params FROM runs")).all()}
        ddl = c.execute(text("SELECT sql FROM sqlite_master WHERE name = 'runs'")).scalar()
    engine.dispose()
    assert "AUTOINCREMENT" in ddl.upper()
    old_worker = {"rs_fit": "full", "rs_scale_inputs": False, "b0_windows": "all", "eval_episodes": 100,
                  "summary_episodes": 50}
    p_inv, p_grid = stored[inv["id"]], stored[grid["id"]]
    assert {k: p_inv[k] for k in old_worker} == old_worker == {k: p_grid[k] for k in old_worker}
    assert (p_inv["rule_scope"], p_inv["b0_episodes"], p_grid["rule_scope"], p_grid["b0_episodes"]) == \
        ("window", 2000, "marked", 100)
    assert (p_inv["env"], p_inv["k"], p_inv["n"], p_inv["l"], p_inv["seed"]) == ("inventory", 100, 1, 7, 3)
    assert p_inv["env_kwargs"] == inv["env_kwargs"] and p_grid["dqn"] == grid["dqn"]
    assert RunParams.model_validate(p_inv).resolved().model_dump()["b0_windows"] == "all"  # a valid RunParams
    with make_session_factory(make_engine(sqlite_url))() as s:
        from iters.api.routers.common import run_out
        from iters.store.models import Run

        assert run_out(s.get(Run, grid["id"])).params.rs_fit == "full"

def test_migration_0009_moves_the_claim_control_state_out_of_timings(db_url: str) -> None:
    """Down to 0008, an iteration holds its claim log, phases done and re-enqueues in ``timings`` (and a
    ``claim_token``); up again they are in their own columns with the same values and timings keeps only
    the measured times; down again puts them back. On SQLite and PostgreSQL."""
    import json

    from iters.store.migrate import downgrade_db, upgrade_db

    world = World(db_url)
    run = world.create_run()
    world.close()
    downgrade_db(db_url, "0008")
    control = {"claims": [{"phase": "init", "worker": "w:1", "attempt": 1, "at": "2027-01-01T00:00:00",
                           "steps_done": 0}],
               "phases_done": ["init"], "requeued": {"train_iteration": {"at": "2027-01-01T00:01:00", "claims": 1}}}
    old_timings = {"init": {"buffer0_s": 1.5}, "enqueue_failed_at": "2027-01-01T00:02:00+00:00", **control}
    engine = make_engine(db_url)
    with engine.begin() as c:
        c.execute(text("INSERT INTO iterations (run_id, \"index\", status, progress, steps_done, metrics, timings, "
                       "summary_version, claim_token, attempts, created_at, updated_at) VALUES (:r, 1, 'training', 0, 0, "
                       ":m, :t, 0, 'abc', 1, :now, :now)"),
                  {"r": run["id"], "m": json.dumps({}), "t": json.dumps(old_timings), "now": "2027-01-01 00:00:00"})
    engine.dispose()
    upgrade_db(db_url)
    engine = make_engine(db_url)
    with make_session_factory(engine)() as s:
        it = it_repo.get_iteration(s, run["id"], 1)
        assert (it.claims, it.phases_done, it.requeued) == (control["claims"], ["init"], control["requeued"])
        assert it.timings == {"init": {"buffer0_s": 1.5}}  # enqueue_failed_at has a column of its own (0010)
        assert it.enqueue_failed_at == datetime(2027, 1, 1, 0, 2, tzinfo=timezone.utc)
        assert claims.phases_done(it) == ["init"] and claims.last_claimed_phase(it) == "init"
    with engine.connect() as c:
        cols = set(c.execute(text("SELECT * FROM iterations")).keys())
    assert {"claims", "phases_done", "requeued"} <= cols and "claim_token" not in cols
    engine.dispose()
    downgrade_db(db_url, "0008")
    engine = make_engine(db_url)
    with engine.connect() as c:
        t = c.execute(text("SELECT timings FROM iterations")).scalar()
    engine.dispose()
    assert (json.loads(t) if isinstance(t, str) else t) == old_timings
    upgrade_db(db_url)


def test_migration_0010_moves_the_enqueue_failure_out_of_timings(db_url: str) -> None:
    """Down to 0009, a noted enqueue failure is an ISO time in ``timings``; up again it is the iteration's
    ``enqueue_failed_at`` (in UTC, whichever offset it was written with) and timings keeps the measured times
    only; down again puts it back in UTC. An iteration without one stays without. On SQLite and PostgreSQL."""
    import json

    from iters.store.migrate import downgrade_db, upgrade_db

    world = World(db_url)
    run = world.create_run()
    world.close()
    downgrade_db(db_url, "0009")
    written = {1: "2027-01-01T01:02:03+02:00", 2: "2027-01-01T00:02:00", 3: None}
    engine = make_engine(db_url)
    with engine.begin() as c:
        for index, failed_at in written.items():
            timings = {"train": {"chunk_s": 2.0}, **({"enqueue_failed_at": failed_at} if failed_at else {})}
            c.execute(text("INSERT INTO iterations (run_id, \"index\", status, progress, steps_done, metrics, "
                           "timings, summary_version, claims, phases_done, requeued, attempts, created_at, "
                           "updated_at) VALUES (:r, :i, 'done', 0, 0, :m, :t, 0, :e, :e, :o, 1, :now, :now)"),
                      {"r": run["id"], "i": index, "m": json.dumps({}), "t": json.dumps(timings),
                       "e": json.dumps([]), "o": json.dumps({}), "now": "2027-01-01 00:00:00"})
    engine.dispose()
    upgrade_db(db_url)
    utc = timezone.utc
    engine = make_engine(db_url)
    with make_session_factory(engine)() as s:
        rows = {i: it_repo.get_iteration(s, run["id"], i) for i in written}
        assert {i: it.enqueue_failed_at for i, it in rows.items()} == {
            1: datetime(2026, 12, 31, 23, 2, 3, tzinfo=utc), 2: datetime(2027, 1, 1, 0, 2, tzinfo=utc), 3: None}
        assert all(it.timings == {"train": {"chunk_s": 2.0}} for it in rows.values())
        assert [claims.enqueue_failed(rows[i]) for i in written] == [True, True, False]
    engine.dispose()
    downgrade_db(db_url, "0009")
    engine = make_engine(db_url)
    with engine.connect() as c:
        stored = {i: (json.loads(t) if isinstance(t, str) else t) for i, t in c.execute(
            text("SELECT \"index\", timings FROM iterations WHERE run_id = :r"), {"r": run["id"]}).all()}
        cols = set(c.execute(text("SELECT * FROM iterations")).keys())
    engine.dispose()
    assert "enqueue_failed_at" not in cols
    assert {i: t.get("enqueue_failed_at") for i, t in stored.items()} == {
        1: "2026-12-31T23:02:03+00:00", 2: "2027-01-01T00:02:00+00:00", 3: None}
    upgrade_db(db_url)
