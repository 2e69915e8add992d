"""The environments the API offers: a thin, injectable view of ``iters.core.envs.registry``."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from iters.core.spec import TaskSpec


class TaskCatalog(Protocol):
    def list_tasks(self) -> Sequence[TaskSpec]: ...

    def get_task(self, name: str) -> TaskSpec | None: ...


class RegistryCatalog:
    """The core registry (numpy-only; heavy env packages are imported lazily by ``make_env``)."""

    def __init__(self) -> None:
        self._cache: dict[str, TaskSpec] = {}
        self._registry().load_plugins()  # a bad plug-in stops the API at start (PluginError), not a request

    def _registry(self) -> Any:
        from iters.core.envs import registry

        return registry

    def list_tasks(self) -> Sequence[TaskSpec]:
        return list(self._registry().list_tasks())

    def get_task(self, name: str) -> TaskSpec | None:
        task = self._cache.get(name)
        if task is None:
            try:
                task = self._registry().get_task(name)
            except (KeyError, ValueError, LookupError):
                return None
            self._cache[name] = task
        return task

