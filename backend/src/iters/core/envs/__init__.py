"""Environment plug-ins: task specs and gymnasium envs (see :mod:`iters.core.envs.registry`).

Every env's ``reset``/``step`` info carries ``frame`` (JSON, what the UI player draws for the new
state), ``state`` (the feature vector) and, on ``step``, ``r_true`` (nan without a true reward).
Frame schemas by ``TaskSpec.renderer``:

- ``gridworld``: size, agent [x, y], goal [x, y], orient (0 N, 1 E, 2 S, 3 W; y grows downwards),
  orient_name, step, action (None at reset), at_goal.
- ``inventory``: day (0 at reset), days, stock (after today's sales), max_stock, bought, demand
  (None at reset), sold, unmet, orders_last_week.
- ``highway``: lanes_count, lane_width (m), ego_x, ego_speed, crashed, time, vehicles: list of
  {x, y, vx, vy, heading, speed, lane, length, width, is_ego, crashed} in metres / m/s / rad,
  within 120 m of the ego (lane centres at y = lane · lane_width).
- ``table``: features {name: value}.
"""
from iters.core.envs.registry import UnknownTaskError, get_task, list_tasks, register_task, task_names

__all__ = ["UnknownTaskError", "get_task", "list_tasks", "register_task", "task_names"]
