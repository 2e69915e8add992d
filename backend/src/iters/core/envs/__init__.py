"""Environment plug-ins: task specs and gymnasium envs (see :mod:`iters.core.envs.registry`)."""
from iters.core.envs.registry import UnknownTaskError, get_task, list_tasks, register_task, task_names

__all__ = ["UnknownTaskError", "get_task", "list_tasks", "register_task", "task_names"]
