"""The task queue as the API sees it: a Celery client that enqueues worker tasks by name.

The API never imports the worker (it needs torch); it only sends task names. The worker builds its
Celery app from :func:`make_celery` too, so both sides share broker settings.
"""
from __future__ import annotations

from typing import Any, Protocol

from celery import Celery

from iters.settings import Settings, get_settings

# Task names: the contract between the API and the worker.
START_RUN = "iters.start_run"
TRAIN_ITERATION = "iters.train_iteration"
APPLY_FEEDBACK = "iters.apply_feedback"
# After a run was deleted: remove its artifact directory on the worker side (kwargs: run_id).
DELETE_RUN_FILES = "iters.delete_run_files"
TRAINING_QUEUE = "training"


def transport_options(broker_url: str, visibility_timeout_s: int) -> dict[str, Any]:
    """Broker transport options: a visibility timeout where the transport has one (Redis, SQS).

    kombu's SQLAlchemy transport passes its options to ``create_engine`` and has no visibility
    timeout (a message taken by a killed worker is never redelivered), so it gets none; the worker's
    recovery sweep (heartbeat-based) re-enqueues such work on every transport.
    """
    scheme = broker_url.split("://", 1)[0].lower()
    if scheme in ("redis", "rediss", "redis+socket", "sentinel", "sqs"):
        return {"visibility_timeout": visibility_timeout_s}
    return {}


EMBEDDED_POLL_S = 0.05


def _poll_embedded_broker_often() -> None:
    """The embedded broker is a table that kombu polls, by default once a second while it is empty: a
    submit then waits up to that long twice (feedback task, next chunk). kombu's SQLAlchemy transport
    hands its transport options to ``create_engine``, so the interval is set on the transport class."""
    from kombu.transport import sqlalchemy as kombu_sqla

    kombu_sqla.Transport.polling_interval = EMBEDDED_POLL_S


def make_celery(settings: Settings | None = None, name: str = "iters") -> Celery:
    """A Celery app configured for long, idempotent training tasks."""
    s = settings or get_settings()
    if s.broker_url.startswith("sqla+sqlite:///"):
        from pathlib import Path

        Path(s.broker_url.removeprefix("sqla+sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    if s.broker_url.startswith("sqla+"):
        _poll_embedded_broker_often()
    transport = transport_options(s.broker_url, s.visibility_timeout_s)
    app = Celery(name, broker=s.broker_url, backend=s.result_backend)
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_default_queue=TRAINING_QUEUE,
        broker_transport_options=transport,
        result_backend_transport_options=transport if (s.result_backend or "").startswith("redis") else {},
        broker_connection_retry_on_startup=True,
        task_ignore_result=True,
        task_serializer="json",
        accept_content=["json"],
    )
    return app


def broker_reachable(broker_url: str, timeout_s: float = 2.0) -> bool:
    """Whether the broker answers within about ``timeout_s`` (a fresh connection; Redis is pinged)."""
    from kombu import Connection

    scheme = broker_url.split("://", 1)[0].lower()
    redis = scheme in ("redis", "rediss", "redis+socket", "sentinel")
    options = {"socket_timeout": timeout_s, "socket_connect_timeout": timeout_s} if redis else {}
    try:
        with Connection(broker_url, connect_timeout=timeout_s, transport_options=options) as conn:
            conn.ensure_connection(max_retries=1, interval_start=0, interval_step=0, timeout=timeout_s)
            channel = conn.default_channel
            if redis:
                channel.client.ping()
        return True
    except Exception:
        return False


class TaskQueue(Protocol):
    def enqueue(self, task: str, **kwargs: Any) -> None: ...


class CeleryQueue:
    """Sends tasks to the broker by name."""

    def __init__(self, app: Celery | None = None) -> None:
        self._app = app or make_celery()

    def enqueue(self, task: str, **kwargs: Any) -> None:
        self._app.send_task(task, kwargs=kwargs, queue=TRAINING_QUEUE)

    def ping(self) -> bool:
        """Whether the broker answers (``/healthz``)."""
        return broker_reachable(self._app.conf.broker_url)
