"""ITERS Studio worker: ``celery -A iters_worker.app worker -Q training``.

- ``app``: the Celery app (shared config from ``iters.queue.make_celery``; recovery sweep on start).
- ``tasks``: ``iters.start_run``, ``iters.train_iteration``, ``iters.apply_feedback`` (thin adapters).
- ``pipeline``: the phases (claim, heartbeat, core step, fenced store writes, follow-ups), no Celery.
- ``store_ops``: claims with a per-phase attempt cap, auto marks, the abandoned-work sweep.
- ``steps``: ``iters.core.loop`` over ``artifacts_dir/run_<id>`` (torch is imported only here).
- ``measure``: ``python -m iters_worker.measure`` times one iteration split into its parts.

Settings: ``iters_worker.config`` (the variables a deployer sets are in docs/configuration.md).
"""
