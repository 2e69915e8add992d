"""Environment plug-ins: TaskSpecs from installed packages and from ``ITERS_TASK_PLUGINS``.

Two ways in, read alike by the API, the worker and the ``iters`` command (each loads them when it starts,
through :func:`iters.core.envs.registry.load_plugins`):

- an entry point in the group ``iters.tasks`` of an installed package, e.g. in its pyproject.toml
  ``[project.entry-points."iters.tasks"] mountaincar = "iters_mountaincar:task"``;
- ``ITERS_TASK_PLUGINS=module:factory[,module:factory...]``.

Each entry names a TaskSpec, or a callable without arguments returning a TaskSpec or a list of them.
The factory runs in the API process too: it must not import torch (``make_env`` may import what the
env needs). Everything is checked here, so a bad plug-in stops the process at start with a
:class:`PluginError` that names the plug-in and what to fix.
"""
from __future__ import annotations

import importlib
import math
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

from iters.core.spec import FeatureSpec, TaskSpec

ENTRY_POINT_GROUP = "iters.tasks"
ENV_VAR = "ITERS_TASK_PLUGINS"
_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,39}$")
_FIELD = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")  # a feature name rules can refer to


class PluginError(RuntimeError):
    """A plug-in could not be loaded or is not a valid TaskSpec; the message says which and why."""


@dataclass(frozen=True)
class PluginSource:
    """Where a plug-in comes from: ``origin`` (entry point or setting) and ``target`` (``module:attr``)."""

    origin: str
    target: str

    def __str__(self) -> str:
        return f"{self.origin} {self.target!r}"


def configured_sources(env_value: str | None = None, *, include_entry_points: bool = True) -> list[PluginSource]:
    """The plug-ins to load: installed entry points, then ``ITERS_TASK_PLUGINS`` (or ``env_value``)."""
    out = []
    if include_entry_points:
        out += [PluginSource(f"entry point {ep.name!r} ({ENTRY_POINT_GROUP})", ep.value)
                for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name)]
    value = os.environ.get(ENV_VAR, "") if env_value is None else env_value
    out += [PluginSource(ENV_VAR, t.strip()) for t in value.split(",") if t.strip()]
    return out


def _import(source: PluginSource) -> Any:
    module_name, sep, attr = source.target.partition(":")
    if not sep or not module_name or not attr:
        raise PluginError(f"plug-in {source}: write it as module:factory (e.g. my_envs:task)")
    try:
        obj: Any = importlib.import_module(module_name)
    except Exception as exc:  # any import-time failure of the plug-in's own code
        raise PluginError(f"plug-in {source}: importing {module_name!r} failed: {type(exc).__name__}: {exc}") from exc
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise PluginError(f"plug-in {source}: module {module_name!r} has no {attr!r}") from None
    return obj


def _specs(source: PluginSource, obj: Any) -> list[TaskSpec]:
    if callable(obj) and not isinstance(obj, TaskSpec):
        try:
            obj = obj()
        except Exception as exc:
            raise PluginError(f"plug-in {source}: the factory raised {type(exc).__name__}: {exc}") from exc
    items = [obj] if isinstance(obj, TaskSpec) else list(obj) if isinstance(obj, Iterable) and \
        not isinstance(obj, (str, bytes, dict)) else None
    if not items or not all(isinstance(t, TaskSpec) for t in items):
        got = type(obj).__name__ if items is None or not items else \
            ", ".join(sorted({type(t).__name__ for t in items if not isinstance(t, TaskSpec)}))
        raise PluginError(f"plug-in {source}: expected a TaskSpec or a non-empty list of TaskSpecs "
                          f"(iters.core.spec.TaskSpec, e.g. from iters.core.envs.generic.task_from_gym), got {got}")
    return items


def check_task(spec: TaskSpec, where: str = "") -> None:
    """Raise :class:`PluginError` unless ``spec`` is a TaskSpec ITERS can run and the API can describe."""
    def bad(msg: str) -> PluginError:
        return PluginError(f"{where}task {getattr(spec, 'name', '?')!r}: {msg}")

    if not isinstance(spec.name, str) or not _NAME.match(spec.name):
        raise bad("the name must be 1-40 lower-case letters, digits, '_' or '-', starting with a letter")
    if not isinstance(spec.features, tuple) or not spec.features or \
            not all(isinstance(f, FeatureSpec) for f in spec.features):
        raise bad("features must be a non-empty tuple of iters.core.spec.FeatureSpec")
    names = [f.name for f in spec.features]
    for f in spec.features:
        if not isinstance(f.name, str) or not _FIELD.match(f.name):
            raise bad(f"feature name {f.name!r} must be an identifier (letters, digits, '_'), as rules use it")
        if f.kind not in ("discrete", "continuous"):
            raise bad(f"feature {f.name!r}: kind must be 'discrete' or 'continuous', not {f.kind!r}")
        try:
            low, high = float(f.low), float(f.high)
        except (TypeError, ValueError):
            raise bad(f"feature {f.name!r}: low and high must be numbers") from None
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise bad(f"feature {f.name!r}: bounds must be finite with low <= high (got {f.low}, {f.high})")
    if len(set(names)) != len(names):
        raise bad(f"feature names repeat: {sorted({n for n in names if names.count(n) > 1})}")
    if not isinstance(spec.actions, tuple) or len(spec.actions) < 2 or \
            not all(isinstance(a, str) and a for a in spec.actions):
        raise bad("actions must be a tuple of at least two non-empty names")
    if len(set(spec.actions)) != len(spec.actions):
        raise bad("action names repeat")
    for attr in ("make_env", "state_of", "metrics"):
        if not callable(getattr(spec, attr)):
            raise bad(f"{attr} must be callable")
    if not isinstance(spec.defaults, dict):
        raise bad("defaults must be a dict")
    kinds = set(spec.explanation_kinds)
    if not kinds or not kinds <= {"feature", "action", "rule"}:
        raise bad("explanation_kinds must be a non-empty subset of ('feature', 'action', 'rule')")


def load_sources(sources: Iterable[PluginSource], taken: Iterable[str]) -> list[TaskSpec]:
    """Import and check every plug-in; names must not repeat among them or clash with ``taken``."""
    seen: dict[str, str] = {n: "a built-in task" for n in taken}
    out = []
    for source in sources:
        for spec in _specs(source, _import(source)):
            check_task(spec, f"plug-in {source}: ")
            if spec.name in seen:
                raise PluginError(f"plug-in {source}: task name {spec.name!r} is already taken by {seen[spec.name]}; "
                                  "give the TaskSpec another name")
            seen[spec.name] = f"plug-in {source}"
            out.append(spec)
    return out
