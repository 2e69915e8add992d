"""The same tasks on the embedded default broker (kombu's SQLAlchemy transport on SQLite)."""
from __future__ import annotations

from pathlib import Path

from iters.queue import START_RUN, CeleryQueue, make_celery
from iters.settings import Settings
from iters.store import iterations as its
from iters.store.models import Run

from .conftest import new_run
from .harness import Worker, wait_until, worker_env


def test_auto_run_on_sqlalchemy_transport(store, tmp_path: Path):
    db_url, factory = store
    broker = f"sqla+sqlite:///{tmp_path / 'broker.db'}"
    env = worker_env(db_url, broker, tmp_path / "artifacts", ITERS_STEPS="fakes:FakeSteps")
    run_id = new_run(factory, auto=True, n=2)
    queue = CeleryQueue(make_celery(Settings(broker_url=broker, database_url=db_url)))
    queue.enqueue(START_RUN, run_id=run_id)
    w = Worker(env, "embedded", tmp_path)
    try:
        def status() -> str:
            with factory() as s:
                return s.get(Run, run_id).status
        wait_until(lambda: status() == "done", 90, "the auto run to finish", workers=[w])
        with factory() as s:
            rows = its.list_iterations(s, run_id)
            assert [r.status for r in rows] == ["done", "done"]
            assert all(r.metrics["feedback"]["marks"] == 1 for r in rows)
    finally:
        w.stop()
