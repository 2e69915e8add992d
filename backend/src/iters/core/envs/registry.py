"""Task registry: the built-in tasks (gridworld, inventory, highway, cartpole) and plug-ins.

Importing this module needs only numpy and gymnasium (no torch, no highway_env). It also registers
the gymnasium ids ``iters/GridWorld-v0``, ``iters/Inventory-v0`` and ``iters/Highway-v0``.
Specs are built on first use; :func:`get_task` / :func:`list_tasks` return copies whose
``defaults`` dicts may be mutated freely. Plug-ins (:mod:`iters.core.envs.plugins`: the ``iters.tasks``
entry points and ``ITERS_TASK_PLUGINS``) are loaded by :func:`load_plugins`, which the API, the worker
and the ``iters`` command call when they start, and at the latest on the registry's first use.
"""
from __future__ import annotations

import copy
import dataclasses
import threading
from typing import Callable

import gymnasium as gym

from iters.core.envs import plugins
from iters.core.spec import TaskSpec


class UnknownTaskError(KeyError):
    """Raised by :func:`get_task` for a name that is not registered."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else "unknown task"


def _gridworld() -> TaskSpec:
    from iters.core.envs import gridworld
    return gridworld.build_task()


def _inventory() -> TaskSpec:
    from iters.core.envs import inventory
    return inventory.build_task()


def _highway() -> TaskSpec:
    from iters.core.envs import highway
    return highway.build_task()


def _cartpole() -> TaskSpec:
    from iters.core.envs.generic import task_from_gym
    return task_from_gym(
        "cartpole", "CartPole-v1", title="CartPole (generic plug-in)",
        description="gymnasium CartPole-v1 through task_from_gym: any discrete-action Box env plugs in this way.",
        action_names=("push_left", "push_right"),
    )


_FACTORIES: dict[str, Callable[[], TaskSpec]] = {
    "gridworld": _gridworld, "inventory": _inventory, "highway": _highway, "cartpole": _cartpole,
}
BUILTIN_TASKS: tuple[str, ...] = tuple(_FACTORIES)  # the package's own tasks (plug-ins come on top)
_TASKS: dict[str, TaskSpec] = {}
_ORDER: list[str] = list(_FACTORIES)  # registration order, stable whatever gets built first


def register_task(spec: TaskSpec, *, replace: bool = False) -> None:
    """Add a task; raise ``ValueError`` if the name is taken (unless ``replace``)."""
    if not isinstance(spec, TaskSpec):
        raise TypeError(f"register_task needs a TaskSpec, got {type(spec).__name__}")
    if not replace and (spec.name in _TASKS or spec.name in _FACTORIES):
        raise ValueError(f"task {spec.name!r} is already registered (pass replace=True to override)")
    _FACTORIES.pop(spec.name, None)
    _TASKS[spec.name] = spec
    if spec.name not in _ORDER:
        _ORDER.append(spec.name)


_LOCK = threading.RLock()  # the API resolves tasks from several threads; build each spec once
_PLUGINS: list[str] | None = None  # names registered by load_plugins, once it has run


def load_plugins() -> list[str]:
    """Register every configured plug-in once per process; returns their task names.

    Raises :class:`~iters.core.envs.plugins.PluginError` naming the plug-in and what to fix (an import
    error, a factory that does not return TaskSpecs, an invalid spec, a name already taken).
    """
    global _PLUGINS
    with _LOCK:
        if _PLUGINS is None:
            specs = plugins.load_sources(plugins.configured_sources(), taken=list(_ORDER))
            for spec in specs:
                register_task(spec)
            _PLUGINS = [s.name for s in specs]
        return list(_PLUGINS)


def _names() -> list[str]:
    load_plugins()
    return list(_ORDER)


def _resolve(name: str) -> TaskSpec:
    with _LOCK:
        load_plugins()
        if name not in _TASKS:
            if name not in _FACTORIES:
                raise UnknownTaskError(f"unknown task {name!r}; known tasks: {', '.join(sorted(_names()))}")
            _TASKS[name] = _FACTORIES[name]()
            _FACTORIES.pop(name, None)
        return _TASKS[name]


def _copy(spec: TaskSpec) -> TaskSpec:
    return dataclasses.replace(spec, defaults=copy.deepcopy(spec.defaults), env_kwargs=copy.deepcopy(spec.env_kwargs))


def get_task(name: str) -> TaskSpec:
    """The task called ``name``; raises :class:`UnknownTaskError` listing the known names."""
    return _copy(_resolve(name))


def list_tasks() -> list[TaskSpec]:
    """All registered tasks, built-ins first."""
    return [_copy(_resolve(n)) for n in _names()]


def task_names() -> list[str]:
    """Registered names without building any spec."""
    return _names()


GYM_IDS = {
    "iters/GridWorld-v0": "iters.core.envs.gridworld:GridWorldEnv",
    "iters/Inventory-v0": "iters.core.envs.inventory:InventoryEnv",
    "iters/Highway-v0": "iters.core.envs.highway:make_env",
}
for _id, _entry in GYM_IDS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, disable_env_checker=True)
