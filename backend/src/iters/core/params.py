"""The parameters of one ITERS run, defined once: :class:`RunParams`.

Every algorithm knob a run has is a field here, with its type, bounds, description and default. The
REST API validates ``POST /runs`` with this model, stores its resolved values on the run and describes
them in ``GET /envs`` (the new-run form is generated from that description); the worker builds the
core's :class:`iters.core.loop.RunConfig` (these fields plus where the run's files live) from the stored
values alone; ``iters reproduce`` builds the same model from its command line.

A field whose default is ``None`` takes the environment's default (``TaskSpec.defaults[name]``), else the
global one in :data:`GLOBAL_DEFAULTS`; :func:`resolve_params` is the one place that does this. The other
fields have one default for every environment. Adding a knob
means adding a field here (and, when its default depends on the environment, a key to the task's
``defaults``), then reading it where it is used.

Imports no torch (the API uses it).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Literal, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field
from annotated_types import Ge, Le

if TYPE_CHECKING:
    from iters.core.spec import TaskSpec

__all__ = ["RunParams", "ParamError", "GLOBAL_DEFAULTS", "resolve_params", "param_fields", "describe_params",
           "DQN_PARAMS", "RS_FIT_MODES"]

RS_FIT_MODES = ("incremental", "full")  # reward_model.FIT_MODES (that module imports torch)
INT32_MAX = 2_147_483_647

#: Defaults for what an environment's ``TaskSpec.defaults`` does not set.
GLOBAL_DEFAULTS: dict[str, Any] = {
    "m": 10, "l": 5, "p": 10000, "b0_episodes": 100, "b0_policy": "random", "b0_windows": "all",
    "rule_scope": "marked", "noise_std": 0.001, "n_envs": 1,
}

# DQN parameters a run may override: (type, low, high).
DQN_PARAMS: dict[str, tuple[type, float, float]] = {
    "learning_rate": (float, 1e-8, 1.0),
    "buffer_size": (int, 1, 10_000_000),
    "learning_starts": (int, 0, 10_000_000),
    "batch_size": (int, 1, 65_536),
    "train_freq": (int, 1, 100_000),
    "gradient_steps": (int, -1, 10_000),
    "target_update_interval": (int, 1, 10_000_000),
    "gamma": (float, 0.0, 1.0),
    "tau": (float, 0.0, 1.0),
    "exploration_fraction": (float, 0.0, 1.0),
    "exploration_initial_eps": (float, 0.0, 1.0),
    "exploration_final_eps": (float, 0.0, 1.0),
    "max_grad_norm": (float, 0.0, 1e6),
}


class ParamError(ValueError):
    """A parameter value the run cannot use: ``field`` names it (``dqn.gamma``), the message says what to fix."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


class RunParams(BaseModel):
    """Everything that decides how one ITERS run trains (not where its files go). ``None``: the
    environment's default (:func:`resolve_params`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    env: str = Field(..., min_length=1, max_length=100, description="environment name")
    env_kwargs: dict[str, Any] = Field(default_factory=dict, description="environment parameters")
    # ---- the paper's parameters
    k: int | None = Field(None, ge=1, le=10_000_000, description="training steps per iteration")
    n: int | None = Field(None, ge=1, le=1000, description="number of iterations")
    m: int | None = Field(None, ge=1, le=100, description="summary trajectories per iteration")
    l: int | None = Field(None, ge=1, le=100, description="maximum marked steps")  # noqa: E741
    p: int | None = Field(None, ge=1, le=1_000_000, description="augmented copies per mark")
    lmbda: float | None = Field(None, ge=0, le=1e6, description="shaping weight lambda")
    seed: int = Field(0, ge=0, le=INT32_MAX, description="random seed")
    dqn: dict[str, Any] = Field(default_factory=dict, description="DQN parameters overriding the defaults")
    simulated_user: str = Field(
        "default", min_length=1, max_length=100,
        description="which of the env's simulated users answers an auto run (GET /envs lists them)")
    # ---- B⁽⁰⁾, the initial feedback buffer
    b0_episodes: int | None = Field(None, ge=1, le=1_000_000,
                                    description="episodes of the B⁽⁰⁾ policy whose windows fill the initial buffer")
    b0_policy: Literal["random", "m_env"] | None = Field(
        None, description="policy unrolled for B⁽⁰⁾: random actions, or M_env (a DQN trained on R_env for k·n steps)")
    b0_windows: Literal["all", "full"] | None = Field(
        None, description="B⁽⁰⁾ windows: 'all' lengths 1..l at every step (R_s sees unmarked windows of every "
                          "length), or 'full': length l only (R_s then penalises every shorter window; "
                          "reproduces the published GridWorld curves)")
    # ---- marks and R_s
    rule_scope: Literal["marked", "window"] | None = Field(
        None, description="where a rule is evaluated on a window: 'marked' (its first L steps, the marked "
                          "ones) or 'window' (all l step slots, random padding included: the reference's; "
                          "R_s then also penalises prefixes of the pattern)")
    noise_std: float | None = Field(None, ge=0, le=1000,
                                    description="std of the Gaussian noise added to the kept continuous "
                                                "elements of an augmented window")
    rs_fit: Literal["incremental", "full"] = Field(
        "incremental", description="R_s refit after feedback: 'incremental' (Adam on the rows that changed plus a "
                          "rehearsal sample, until the validation loss stalls) or 'full' (the reference's "
                          "RMSprop, 20 epochs over all of B)")
    rs_max_epochs: int = Field(20, ge=1, le=1000,
                               description="most epochs of an incremental R_s refit (it stops sooner once the "
                                           "validation loss stalls); the full refit always trains 20")
    rs_rehearsal: float = Field(1.0, ge=0, le=100,
                                description="unchanged rows an incremental R_s refit rehearses per epoch, relative "
                                            "to the rows that changed (at least 4,096; higher keeps the old fit "
                                            "closer and costs more); the full refit trains on all of B")
    rs_scale_inputs: bool | None = Field(
        None, description="R_s sees window elements scaled to [0, 1] by their bounds (default: the "
                          "environment's, else on with the incremental refit and off with the full one, "
                          "which feeds raw values as the reference does)")
    relabel: bool = Field(True, description="recompute the shaped rewards stored in the replay buffer "
                                                   "whenever R_s changes")
    # ---- summary and evaluation
    summary_episodes: int = Field(50, ge=1, le=100_000,
                                         description="episodes unrolled per iteration; the top m are shown")
    deterministic_summary: bool = Field(True, description="the summary's episodes take the greedy "
                                                                 "action (off: the policy samples)")
    eval_episodes: int = Field(100, ge=1, le=100_000,
                                      description="fixed-seed episodes of each iteration's evaluation")
    # ---- training
    n_envs: int | None = Field(None, ge=1, le=64,
                               description="env processes stepping each chunk (transitions differ with it; "
                                           "a run keeps the number its first chunk used)")

    def resolved(self, task: "TaskSpec | None" = None) -> "RunParams":
        """Every ``None`` filled (see :func:`resolve_params`); the same class as ``self``."""
        return resolve_params(self, task)

    def params(self) -> "RunParams":
        """Only the run's parameters (a subclass's other fields dropped)."""
        return RunParams.model_validate({k: getattr(self, k) for k in RunParams.model_fields})

    def replace(self, **changes: Any) -> Any:
        """A validated copy with ``changes``."""
        return type(self).model_validate({**{k: getattr(self, k) for k in type(self).model_fields}, **changes})


def _derived_default(name: str, values: dict[str, Any]) -> Any:
    if name == "rs_scale_inputs":  # the incremental refit learns better on scaled inputs; the reference's raw
        return values["rs_fit"] == "incremental"
    return None


def _default_for(name: str, task: "TaskSpec") -> Any:
    d = task.defaults
    if d.get(name) is not None:
        return d[name]
    return GLOBAL_DEFAULTS.get(name)


def resolve_params(params: RunParams, task: "TaskSpec | None" = None) -> Any:
    """``params`` with every ``None`` taken from the environment's defaults, then :data:`GLOBAL_DEFAULTS`
    (``rs_scale_inputs``: from ``rs_fit``); env kwargs and DQN overrides merged over the environment's and
    checked. ``task`` defaults to the registry's. Raises :class:`ParamError` naming the field."""
    if task is None:
        from iters.core.envs.registry import get_task

        task = get_task(params.env)
    values = {k: getattr(params, k) for k in type(params).model_fields}
    for name in RunParams.model_fields:
        if name in ("env", "env_kwargs", "dqn") or values[name] is not None:
            continue
        value = _default_for(name, task)
        if value is None:
            value = _derived_default(name, values)
        if value is None:
            raise ParamError(name, f"{name} is required: environment {task.name!r} has no default for it")
        values[name] = value
    values["env_kwargs"] = _check_env_kwargs(task, params.env_kwargs)
    values["dqn"] = _check_dqn({**(task.defaults.get("dqn") or {})}, params.dqn)
    if values["simulated_user"] != "default":
        try:
            task.user(values["simulated_user"])
        except ValueError as exc:
            raise ParamError("simulated_user", str(exc)) from None
    try:
        return type(params).model_validate(values)
    except ValueError as exc:  # an environment default out of bounds: its TaskSpec is wrong
        raise ParamError("env", f"environment {task.name!r} has invalid defaults: {exc}") from None


def _check_env_kwargs(task: "TaskSpec", given: dict[str, Any]) -> dict[str, Any]:
    """The environment's kwargs with ``given`` over them: only declared keys, of the declared value's type."""
    out = {**(task.env_kwargs or {}), **(task.defaults.get("env_kwargs") or {})}
    declared = {**(task.env_kwargs or {}), **(task.defaults.get("env_kwargs") or {})}
    for key, value in given.items():
        field = f"env_kwargs.{key}"
        if key not in declared:
            known = ", ".join(sorted(declared)) or "none"
            raise ParamError(field, f"unknown env_kwargs key {key!r} for {task.name!r}; known keys: {known}")
        default = declared[key]
        if isinstance(default, bool) != isinstance(value, bool) or (
            isinstance(default, (int, float)) and not isinstance(value, (int, float))
        ) or (isinstance(default, str) and not isinstance(value, str)):
            raise ParamError(field, f"env_kwargs.{key} must be of type {type(default).__name__} (default {default!r})")
        if isinstance(value, float) and not math.isfinite(value):
            raise ParamError(field, f"env_kwargs.{key} must be a finite number, got {value}")
        out[key] = value
    return out


def _check_number(field: str, value: Any, kind: type, low: float, high: float) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamError(field, f"{field} must be a number")
    if not math.isfinite(value):  # JSON bodies may carry NaN/Infinity; they would be stored and sent back as null
        raise ParamError(field, f"{field} must be a finite number, got {value}")
    if kind is int and not float(value).is_integer():
        raise ParamError(field, f"{field} must be a whole number")
    if value < low or value > high:
        raise ParamError(field, f"{field} must be between {low:g} and {high:g}, got {value}")
    return int(value) if kind is int else float(value)


def _check_arch(field: str, value: Any) -> list[int]:
    """Layer sizes: whole numbers (256.0 is 256, as JSON Schema's integer admits it)."""
    if (not isinstance(value, list) or not 1 <= len(value) <= 8
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer()
                       and 1 <= v <= 4096 for v in value)):
        raise ParamError(field, f"{field} must be a list of 1-8 layer sizes between 1 and 4096, e.g. [256, 256]")
    return [int(v) for v in value]


def _check_dqn(dqn: dict[str, Any], given: dict[str, Any]) -> dict[str, Any]:
    """The environment's DQN kwargs with the overrides in ``given`` (checked) over them."""
    for key, value in given.items():
        if key in dqn and dqn[key] == value:  # the environment's own value (a resolved run, resolved again)
            continue
        if key in ("net_arch", "policy_kwargs"):
            if key == "policy_kwargs" and (not isinstance(value, dict) or set(value) != {"net_arch"}):
                raise ParamError("dqn.policy_kwargs",
                                 "dqn.policy_kwargs may only set net_arch, e.g. {\"net_arch\": [256, 256]}")
            arch = _check_arch(f"dqn.{key}", value["net_arch"] if key == "policy_kwargs" else value)
            dqn["policy_kwargs"] = {**(dqn.get("policy_kwargs") or {}), "net_arch": arch}
            continue
        if key not in DQN_PARAMS:
            raise ParamError(f"dqn.{key}", f"unknown DQN parameter {key!r}; allowed: "
                             f"{', '.join(sorted([*DQN_PARAMS, 'net_arch', 'policy_kwargs']))}")
        kind, low, high = DQN_PARAMS[key]
        dqn[key] = _check_number(f"dqn.{key}", value, kind, low, high)
    return dqn


def _kind(annotation: Any) -> tuple[str, list[Any] | None]:
    if annotation is dict or get_origin(annotation) is dict:
        return "object", None
    args = [a for a in get_args(annotation) if a is not type(None)] or [annotation]
    base = args[0]
    if get_origin(base) is Literal:
        return "choice", list(get_args(base))
    return {bool: "boolean", int: "integer", float: "number", str: "string"}.get(base, "object"), None


def param_fields() -> list[dict[str, Any]]:
    """Each parameter (``env`` aside): name, kind (integer | number | boolean | string | choice | object),
    choices, bounds and description, as :class:`RunParams` declares them."""
    out = []
    for name, info in RunParams.model_fields.items():
        if name == "env":
            continue
        kind, choices = _kind(info.annotation)
        low = next((m.ge for m in info.metadata if isinstance(m, Ge)), None)
        high = next((m.le for m in info.metadata if isinstance(m, Le)), None)
        out.append({"name": name, "kind": kind, "choices": choices, "minimum": low, "maximum": high,
                    "description": info.description or ""})
    return out


def describe_params(task: "TaskSpec") -> list[dict[str, Any]]:
    """:func:`param_fields` with each one's default for ``task`` (what ``None`` resolves to there)."""
    try:
        resolved: Any = resolve_params(RunParams(env=task.name), task)
    except ParamError:  # an environment without a default for some parameter: that one must be given
        plain = RunParams(env=task.name)
        resolved = type("Defaults", (), {name: getattr(plain, name) if getattr(plain, name) is not None
                                         else _default_for(name, task) for name in RunParams.model_fields})
    return [{**f, "default": getattr(resolved, f["name"])} for f in param_fields()]
