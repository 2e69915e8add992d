"""ITERS Studio worker: ``celery -A iters_worker.app worker -Q training``.

- ``app``: the Celery app (shared config from ``iters.queue.make_celery``; recovery sweep on start).
- ``tasks``: ``iters.start_run``, ``iters.train_iteration``, ``iters.apply_feedback`` (thin adapters).
- ``pipeline``: the phases (claim, heartbeat, core step, fenced store writes, follow-ups), no Celery.
- ``store_ops``: claims with a per-phase attempt cap, auto marks, the abandoned-work sweep.
- ``steps``: ``iters.core.loop`` over ``artifacts_dir/run_<id>`` (torch is imported only here).
- ``measure``: ``python -m iters_worker.measure`` times one iteration split into its parts.

Worker settings (``ITERS_*``, besides the shared ones): ``HEARTBEAT_S`` (5), ``STALE_AFTER_S`` (60: a
claim without heartbeat for this long belongs to a dead worker), ``REQUEUE_AFTER_S`` (600),
``MAX_ATTEMPTS`` (3), ``RECOVERY_INTERVAL_S`` (30), ``PROGRESS_INTERVAL_S`` (1), ``PROGRESS_EVERY`` (200
steps), ``SUMMARY_EPISODES`` (50), ``EVAL_EPISODES`` (100), ``B0_EPISODES`` (task default),
``TORCH_THREADS`` (1), ``VISIBILITY_TIMEOUT_S`` (Redis; 6 h, longer than the longest chunk).
"""
