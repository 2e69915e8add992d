"""What the server checks of a request, said in its OpenAPI schema where JSON Schema can say it: the
environments' names, their feature names, users and env kwargs, the DQN overrides. What depends on the run
a request names stays the server's check (e.g. a feature of another environment than the run's: a 409).
"""
from __future__ import annotations

import re
from typing import Any, Sequence

from iters.core.spec import TaskSpec

__all__ = ["constrain"]


def constrain(schema: dict[str, Any], tasks: Sequence[TaskSpec]) -> None:
    """Narrow the component schemas of ``schema`` (in place) to what the server takes with ``tasks``."""
    models = schema.get("components", {}).get("schemas", {})
    names = [t.name for t in tasks]
    for model in ("RunCreate", "RuleValidateIn"):
        env = models.get(model, {}).get("properties", {}).get("env")
        for option in (env.get("anyOf", [env]) if env else []):
            if option.get("type") == "string":
                option["enum"] = names
    _feature_names(models.get("FeatureExplanation"), tasks)
    run_create = models.get("RunCreate")
    if run_create is not None:
        _simulated_users_per_env(run_create, tasks)
        _env_kwargs_per_env(run_create, tasks)
        _dqn_overrides(run_create)


def _feature_names(feature_explanation: dict[str, Any] | None, tasks: Sequence[TaskSpec]) -> None:
    """A feature explanation names features of the environments: a pattern of those names (not an enum, so
    that typed clients keep plain strings). Whether the run's environment has them is the server's check (409:
    the path names the run, the body cannot say which environment that is)."""
    items = (feature_explanation or {}).get("properties", {}).get("features", {}).get("items")
    names = sorted({name for t in tasks for name in t.feature_names})
    if items is None or not names:
        return
    items["pattern"] = "^(?:" + "|".join(re.sub(r"([\\^$.|?*+()\[\]{}])", r"\\\1", n) for n in names) + ")$"


def _per_env(run_create: dict[str, Any], env: str, then: dict[str, Any]) -> None:
    run_create.setdefault("allOf", []).append(
        {"if": {"properties": {"env": {"const": env}}, "required": ["env"]}, "then": then})


def _simulated_users_per_env(run_create: dict[str, Any], tasks: Sequence[TaskSpec]) -> None:
    """``simulated_user`` is one of the users of the run's environment ("default" or one of its variants,
    as ``resolve_params`` checks): an enum of them all, narrowed per environment with if/then. One other than
    "default" needs ``auto`` (the worker answers the run), and an environment without a user takes no ``auto``."""
    props = run_create.get("properties", {})
    prop = props.get("simulated_user")
    if prop is None:
        return
    allowed = {t.name: ["default", *sorted(t.user_variants or {})] for t in tasks}
    every = sorted({u for users in allowed.values() for u in users})
    prop["enum"] = every
    for name, users in allowed.items():
        if len(users) < len(every):
            _per_env(run_create, name, {"properties": {"simulated_user": {"enum": users}}})
    if "auto" in props:
        for task in tasks:
            if task.simulated_user is None:
                _per_env(run_create, task.name, {"properties": {"auto": {"const": False}}})
        run_create.setdefault("allOf", []).append({
            "if": {"properties": {"simulated_user": {"not": {"const": "default"}}}, "required": ["simulated_user"]},
            "then": {"properties": {"auto": {"const": True}}, "required": ["auto"]}})


def _kwarg_schema(default: Any, declared: dict[str, Any]) -> dict[str, Any]:
    """A kwarg's value as ``resolve_params`` checks it (the type of its default) and the environment's own
    bounds (``TaskSpec.env_kwargs_schema``)."""
    if isinstance(default, bool):
        out: dict[str, Any] = {"type": "boolean"}
    elif isinstance(default, (int, float)):
        out = {"type": "number"}
    elif isinstance(default, str):
        out = {"type": "string"}
    else:
        out = {}
    return {**out, **declared}


def _env_kwargs_per_env(run_create: dict[str, Any], tasks: Sequence[TaskSpec]) -> None:
    """``env_kwargs`` takes the keys the run's environment declares, each of its default's type and within the
    environment's bounds; an environment that declares none takes ``{}``."""
    if "env_kwargs" not in run_create.get("properties", {}):
        return
    for task in tasks:
        declared = {**(task.env_kwargs or {}), **(task.defaults.get("env_kwargs") or {})}
        props = {key: _kwarg_schema(value, (task.env_kwargs_schema or {}).get(key, {}))
                 for key, value in declared.items()}
        _per_env(run_create, task.name, {"properties": {"env_kwargs": {
            "type": "object", "properties": props, "additionalProperties": False}}})


def _dqn_overrides(run_create: dict[str, Any]) -> None:
    """``RunCreate.dqn`` names the DQN parameters a run may override, each with the type and bounds
    ``resolve_params`` checks (``iters.core.params.DQN_PARAMS``), plus ``net_arch``/``policy_kwargs``."""
    from iters.core.params import DQN_PARAMS

    props = run_create.get("properties", {})
    if "dqn" not in props:
        return
    arch = {"type": "array", "minItems": 1, "maxItems": 8, "items": {"type": "integer", "minimum": 1, "maximum": 4096}}
    typed: dict[str, Any] = {
        key: {"type": "integer" if kind is int else "number", "minimum": low, "maximum": high}
        for key, (kind, low, high) in DQN_PARAMS.items()}
    typed["net_arch"] = arch
    typed["policy_kwargs"] = {"type": "object", "properties": {"net_arch": arch}, "required": ["net_arch"],
                              "additionalProperties": False}
    props["dqn"] = {**props["dqn"], "type": "object", "properties": typed, "additionalProperties": False}
