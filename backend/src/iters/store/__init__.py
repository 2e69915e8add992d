"""The store: SQLAlchemy 2 models, Alembic migrations and repository functions.

- ``db``: ``make_engine(url)``, ``make_session_factory(engine)``, ``session_scope``, ``dispose``.
- ``migrate``: ``upgrade_db(url)`` (also ``iters migrate``).
- ``models``: User, Run, Iteration, TrajectoryRow, Mark, Baseline.
- ``users``, ``runs``, ``iterations`` (the worker's claim/heartbeat/progress/summary/metrics/status),
  ``marks``, ``baselines``: repository functions.
"""
