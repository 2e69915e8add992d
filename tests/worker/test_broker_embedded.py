"""The same tasks on the embedded default broker (kombu's SQLAlchemy transport on SQLite), with the
real GridWorld core in a prefork pool child: the main process stays torch-free, the child disposes the
DB engine it inherited."""
from __future__ import annotations

from pathlib import Path

from iters.queue import START_RUN, CeleryQueue, make_celery
from iters.settings import Settings
from iters.store import iterations as its
from iters.store.models import Run

from .conftest import new_run
from .harness import Worker, wait_until, worker_env

SMALL_DQN = {"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 50, "buffer_size": 5000}


def test_auto_run_on_sqlalchemy_transport_prefork(store, tmp_path: Path):
    db_url, factory = store
    broker = f"sqla+sqlite:///{tmp_path / 'broker.db'}"
    env = worker_env(db_url, broker, tmp_path / "artifacts")
    run_id = new_run(factory, auto=True, n=2, k=200, p=200, dqn=SMALL_DQN, b0_episodes=5, eval_episodes=5,
                     summary_episodes=5)
    queue = CeleryQueue(make_celery(Settings(broker_url=broker, database_url=db_url)))
    queue.enqueue(START_RUN, run_id=run_id)
    w = Worker(env, "embedded", tmp_path, pool="prefork")
    try:
        def status() -> str:
            with factory() as s:
                return s.get(Run, run_id).status
        wait_until(lambda: status() in ("done", "failed"), 180, "the auto run to finish", workers=[w])
        assert status() == "done", w.log()[-3000:]
        with factory() as s:
            rows = its.list_iterations(s, run_id)
            assert [r.status for r in rows] == ["done", "done"]
            assert rows[0].metrics["feedback"]["marks"] >= 1
        log = w.log()
        assert "torch imported in the main process: False" in log
        assert "inherited DB connections disposed" in log
    finally:
        w.stop()
