"""Pydantic v2 request and response schemas of the REST API (``/api/v1``)."""
from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Generic, Literal, TypeVar, get_args

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, field_validator, ValidationInfo

from iters.core.explanations import MAX_STEP, Explanation
from iters.core.params import RunParams
from iters.core.text import NoNulInSchema, SafeStr, json_no_nul

INT32_MAX = 2_147_483_647
T = TypeVar("T")
# Request bodies take JSON types as they are: no "1000" or true for an integer, no 1 for a boolean.
STRICT = ConfigDict(extra="forbid", strict=True)


def _integral(value: Any) -> Any:
    """1.0 is the integer 1 in JSON Schema (and in JavaScript): taken as one; 1.5, "1" and true stay errors."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


# A request body's integer: an int, or a float with no fraction (what the schema's "integer" admits).
JsonInt = Annotated[int, BeforeValidator(_integral)]


JsonDict = Annotated[dict[str, Any], AfterValidator(json_no_nul), NoNulInSchema()]


class ErrorLocation(BaseModel):
    """Where in a rule's text an error is (1-based line and column, 0-based character offset)."""

    line: int
    column: int
    pos: int


class ErrorItem(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ErrorOut(BaseModel):
    """Every 4xx/5xx answer: ``detail`` says what is wrong and what to fix."""

    detail: str
    code: str
    field: str | None = None
    location: ErrorLocation | None = None
    errors: list[ErrorItem] | None = None


class Page(BaseModel, Generic[T]):
    """A page of a list: ``items``, the ``total`` count and the paging used."""

    items: list[T]
    total: int
    limit: int
    offset: int


# ---- environments ------------------------------------------------------------------------------
class FeatureOut(BaseModel):
    name: str
    low: float
    high: float
    kind: Literal["discrete", "continuous"]
    description: str = ""


class SimulatedUserOut(BaseModel):
    """A built-in scripted user of an environment (answers runs created with ``auto``)."""

    name: str
    description: str


class ParamOut(BaseModel):
    """One run parameter as an environment offers it: what it does, its type and its default there."""

    name: str
    kind: Literal["integer", "number", "boolean", "string", "choice", "object"]
    choices: list[str] | None = Field(None, description="the values a choice takes")
    minimum: float | None = None
    maximum: float | None = None
    description: str
    default: Any = Field(..., description="what the run gets when the parameter is omitted")


class EnvOut(BaseModel):
    """An environment offered by the server (a task spec of the core registry)."""

    name: str
    title: str
    description: str
    features: list[FeatureOut]
    actions: list[str]
    defaults: dict[str, Any]
    env_kwargs: dict[str, Any]
    explanation_kinds: list[Literal["feature", "action", "rule"]]
    has_true_reward: bool
    primary_metric: str | None
    renderer: str
    has_simulated_user: bool
    simulated_user_description: str
    simulated_users: list[SimulatedUserOut] = Field(
        default_factory=list, description="the users a run's simulated_user may name (first: the default)")
    window_size: int | None = Field(None, description="(l+1)*|s|+l+1 for the default l")
    params: list[ParamOut] = Field(default_factory=list,
                                   description="every parameter of POST /runs with its default here")


# ---- runs --------------------------------------------------------------------------------------
def _defaults_from_envs(schema: dict[str, Any]) -> None:
    """A run parameter's default is the environment's, which ``GET /envs`` gives: none in the schema (a
    generated client then treats each as optional, as the server does)."""
    for name in RunParams.model_fields:
        schema.get("properties", {}).get(name, {}).pop("default", None)


class RunCreate(RunParams):
    """A new run: every parameter of :class:`RunParams` (omitted ones take the environment's defaults,
    see ``GET /envs``), plus how the run is answered and named."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_defaults_from_envs)

    env: SafeStr = Field(..., min_length=1, max_length=100, description="environment name")
    name: SafeStr = Field("", max_length=200)
    env_kwargs: JsonDict = Field(default_factory=dict, description="environment parameters")
    dqn: JsonDict = Field(default_factory=dict, description="DQN parameters overriding the defaults")
    simulated_user: SafeStr = Field("default", min_length=1, max_length=100,
                                    description="which of the env's simulated users answers an auto run "
                                                "(GET /envs lists them)")
    auto: bool = Field(False, description="answer with the built-in simulated user inside the worker")
    evaluate_baselines: bool = Field(False, description="also train/evaluate M_env and M_true")

    @field_validator("*", mode="before")
    @classmethod
    def _integral_ints(cls, value: Any, info: ValidationInfo) -> Any:
        """An integer parameter sent as 3.0 is 3 (as JsonInt); 3.5, "3" and true stay errors."""
        if isinstance(value, float) and value.is_integer() and info.field_name is not None:
            annotation = cls.model_fields[info.field_name].annotation
            if annotation is int or int in get_args(annotation):
                return int(value)
        return value


class RunOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    env: str
    env_kwargs: dict[str, Any]
    k: int
    n: int
    m: int
    l: int  # noqa: E741
    p: int
    lmbda: float
    dqn: dict[str, Any]
    seed: int
    auto: bool
    simulated_user: str
    evaluate_baselines: bool
    params: RunParams = Field(..., description="every parameter the run trains with, resolved")
    status: Literal["queued", "running", "awaiting_feedback", "stopped", "done", "failed"]
    current_iteration: int
    error: str | None
    parent_run_id: int | None = Field(None, description="the run this one branched from (null: not a branch)")
    forked_from_iteration: int | None = Field(None, description="the parent's iteration the branch starts at")
    branch_kind: Literal["fork", "revert"] | None = Field(
        None, description="fork: a new branch of the parent's feedback; revert: the parent's later iterations, "
                          "kept when the parent went back to forked_from_iteration")
    created_at: datetime
    updated_at: datetime


class BranchIn(BaseModel):
    """Where a branch starts: an iteration whose agent is trained (awaiting feedback or done)."""

    model_config = STRICT
    iteration: JsonInt = Field(..., ge=1, le=INT32_MAX, description="iteration index (1-based)")


class RevertOut(BaseModel):
    run: RunOut = Field(..., description="the run, back at the iteration and awaiting new feedback there")
    kept: RunOut = Field(..., description="a branch holding the run's iterations as they were before")


# ---- iterations and trajectories -----------------------------------------------------------------
# Numbers of a trajectory come from the environment and the learned R_s: one that is NaN or infinite
# (e.g. a diverged R_s) is sent as null, since JSON has no NaN -- hence ``float | None`` below.
class IterationOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    index: int
    status: Literal["training", "awaiting_feedback", "shaping", "done", "failed"]
    progress: float
    steps_done: int
    metrics: dict[str, Any]
    timings: dict[str, Any]
    claims: list[dict[str, Any]] = Field(default_factory=list, description="every claim of a phase by a worker "
                                         "(phase, worker, attempt, at, steps_done; void: not counted)")
    enqueue_failed_at: datetime | None = Field(None, description="when a phase task for the iteration could "
                                               "not be sent (the queue was down); null once it is sent")
    n_marks: int = 0
    attempts: int
    last_error: str | None
    submitted_at: datetime | None
    created_at: datetime
    updated_at: datetime


class BranchRun(BaseModel):
    run: RunOut
    iterations: list[IterationOut]


class BranchFamily(BaseModel):
    """A run with every run it is connected to by fork or revert, the root first."""

    root_id: int
    runs: list[BranchRun]


class StepOut(BaseModel):
    """One step: the state's features before the action, the action, the rewards, and a frame to draw."""

    t: int
    features: dict[str, float | None] = Field(..., description="null where a value is NaN")
    action: int
    action_name: str
    env_reward: float | None = Field(..., description="null if NaN")
    true_reward: float | None
    train_reward: float | None = Field(..., description="null if NaN (e.g. a diverged R_s)")
    shaping: float | None = Field(None, description="λ·R_s at this step under the R_s refitted from this "
                                                    "iteration's feedback (null until then)")
    shaping_before: float | None = Field(None, description="λ·R_s at this step under the R_s this iteration "
                                                           "trained with (null before any feedback was learned)")
    frame: dict[str, Any] | None


class FinalStateOut(BaseModel):
    features: dict[str, float | None] | None
    frame: dict[str, Any] | None


class TrajectoryOut(BaseModel):
    id: int
    rank: int
    env_return: float | None = Field(..., description="null if NaN")
    true_return: float | None
    train_return: float | None = Field(..., description="null if NaN")
    length: int
    metrics: dict[str, Any]
    steps: list[StepOut]
    final: FinalStateOut


class TrajectoryList(BaseModel):
    items: list[TrajectoryOut]
    total: int
    version: int = Field(..., description="changes whenever the stored trajectories change")


class SubmitOut(BaseModel):
    iteration: IterationOut
    enqueued: bool = Field(..., description="false when this was a repeated submit (nothing enqueued)")


# ---- marks -----------------------------------------------------------------------------------
class MarkIn(BaseModel):
    """A marked inclusive step range of one of the iteration's trajectories, with its explanation."""

    model_config = ConfigDict(strict=True)
    trajectory_id: JsonInt = Field(..., ge=1, le=INT32_MAX)
    start_step: JsonInt = Field(..., ge=0, le=MAX_STEP)
    end_step: JsonInt = Field(..., ge=0, le=MAX_STEP)
    explanation: Explanation


class PreviewStep(BaseModel):
    features: dict[str, float]
    action: int
    action_name: str


class PreviewWindow(BaseModel):
    """One augmented window decoded: its L steps and the final state."""

    length: int
    steps: list[PreviewStep]
    final: dict[str, float]


class BufferPreview(BaseModel):
    """Algorithm 1 for this mark against the feedback buffer the submit will update."""

    buffer_size: int = Field(..., description="windows stored in B now")
    matched: int = Field(..., description="stored windows similar to the mark: each gets M + 1")
    matched_marked: int = Field(..., description="of those, windows from earlier marks (M > 0)")
    m_a: float = Field(..., description="the count M_A the mark's own augmented windows get")


class MarkPreviewOut(BaseModel):
    """What a drafted mark will add when the feedback is submitted (the worker's augmentation code)."""

    p: int = Field(..., description="augmented windows the mark adds")
    length: int = Field(..., description="the mark's L (steps)")
    kept: list[str] = Field(..., description="what every augmented window keeps from the mark: feature names, "
                                             "'action', or 'rule' (windows that satisfy it); the rest is random")
    sample: list[PreviewWindow] = Field(..., description="a few of the augmented windows, decoded")
    buffer: BufferPreview | None = Field(None, description="null when the stored buffer cannot be read")
    buffer_note: str | None = Field(None, description="why buffer is null")
    lmbda: float = Field(..., description="λ: the shaping adds λ·R_s per window")


class MarkPatch(BaseModel):
    """Change a mark's trajectory, range and/or explanation (omitted fields stay)."""

    model_config = STRICT
    trajectory_id: Annotated[int, Field(ge=1, le=INT32_MAX), BeforeValidator(_integral)] | None = Field(None, description="move the mark to another trajectory of its iteration")
    start_step: Annotated[int, Field(ge=0, le=MAX_STEP), BeforeValidator(_integral)] | None = None
    end_step: Annotated[int, Field(ge=0, le=MAX_STEP), BeforeValidator(_integral)] | None = None
    explanation: Explanation | None = None


class MarkBase(BaseModel):
    id: int
    iteration: int
    trajectory_id: int
    trajectory_rank: int
    start_step: int
    end_step: int
    explanation: Explanation
    author: str | None
    created_at: datetime


class MarkOut(MarkBase):
    updated_at: datetime
    status: Literal["pending", "applied", "rejected"] = Field(
        "pending", description="pending until the worker learns from the mark (applied); rejected when it "
                               "could not use it: see reason, then edit or delete the mark and submit again "
                               "(a rejected mark left as it is is not learned from)")
    reason: str | None = Field(None, description="why the mark was rejected (what to fix)")


class MarkList(BaseModel):
    items: list[MarkOut]
    total: int


# ---- rules -----------------------------------------------------------------------------------
class RuleValidateIn(BaseModel):
    """Check a rule against an environment's fields; optionally list the steps of a trajectory it matches.

    Give at least one of ``env``, ``run_id`` or ``trajectory_id`` (the environment comes from it)."""

    # "allOf": [{"anyOf": ...}] rather than a bare anyOf, so generated clients intersect it with the
    # properties (openapi-typescript turns a bare one into a union).
    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra={"allOf": [{"anyOf": [
        {"required": ["env"], "properties": {"env": {"type": "string"}}},
        {"required": ["run_id"], "properties": {"run_id": {"type": "integer"}}},
        {"required": ["trajectory_id"], "properties": {"trajectory_id": {"type": "integer"}}},
    ]}]})
    env: SafeStr | None = Field(None, max_length=100, description="environment (or give run_id)")
    rule: str = Field(..., max_length=2000)
    run_id: Annotated[int, Field(ge=1, le=INT32_MAX), BeforeValidator(_integral)] | None = None
    trajectory_id: Annotated[int, Field(ge=1, le=INT32_MAX), BeforeValidator(_integral)] | None = None


class RuleValidateOut(BaseModel):
    valid: bool
    error: str | None = None
    location: ErrorLocation | None = None
    fields: list[str]
    matching_steps: list[int] | None = Field(
        None, description="steps of the trajectory covered by at least one window of l consecutive steps "
                          "(the run's l; all of a shorter trajectory) that satisfies the rule"
    )
    description: str | None = Field(
        None, description="what a valid rule matches, in one plain sentence (action names for action ids; "
                          "windows of the run's l steps, else the environment's default l)"
    )


# ---- events and export -------------------------------------------------------------------------
class ExportMark(MarkBase):  # a mark as exported: no edit time
    pass


class RunExport(BaseModel):
    run: RunOut
    iterations: list[IterationOut]
    marks: list[ExportMark]


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: bool
    broker: bool | None = Field(None, description="the task queue's broker answers (null: not checked)")
    down: list[Literal["database", "broker"]] = Field(default_factory=list, description="what does not answer")
    version: str


# ---- what a run is doing, and how fast this machine's workers are ---------------------------------
class ActivityOut(BaseModel):
    """What a run is doing now, for someone who waits."""

    phase: str = Field(..., description="a worker phase (b0_policy, b0, baselines, training, summary, evaluating, "
                                        "augmenting, fitting), or starting (init, train, feedback), waiting (for a "
                                        "worker), awaiting_feedback, stopped, done, failed")
    label: str = Field(..., description="what the phase does, to show")
    iteration: int | None
    done: int | None = Field(None, description="how far the phase is, in `unit`")
    total: int | None
    unit: str = Field("", description="steps, episodes, marks or epochs")
    since: datetime | None = Field(None, description="when the phase began")
    eta_s: float | None = Field(None, description="seconds left at the phase's speed so far")
    queue_position: int | None = Field(None, description="while waiting: 1 = next for a free worker")
    busy: int = Field(0, description="while waiting: phases the workers are doing for other runs now")


class EnvSpeedOut(BaseModel):
    """What this machine's workers measured for an environment (none of it before a first run)."""

    env: str
    chunks: int = Field(..., description="finished chunks the figures come from")
    steps_per_s: float | None = Field(None, description="training steps per second")
    iteration_overhead_s: float | None = Field(None, description="per iteration: summary, evaluation, storing")
    feedback_s: float | None = Field(None, description="a submit's refit: augment, B/M, R_s")
    start_s: float | None = Field(None, description="before the first chunk: B⁽⁰⁾ and any baselines")
