"""SQLAlchemy 2 typed models of the store: users, runs, iterations, trajectories, marks, baselines.

JSON columns use ``JSON`` (JSONB on PostgreSQL). Every timestamp is timezone-aware UTC.
The schema is created by the Alembic migrations in ``iters/store/migrations`` (``upgrade_db``);
``Base.metadata.create_all`` is only used to compare models with migrations in tests.
"""
from __future__ import annotations

from datetime import datetime, timezone
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    TypeDecorator,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

JSONType = JSON().with_variant(JSONB(), "postgresql")

RUN_STATUSES = ("queued", "running", "awaiting_feedback", "stopped", "done", "failed")
RUN_TERMINAL = ("stopped", "done", "failed")
ITERATION_STATUSES = ("training", "awaiting_feedback", "shaping", "done", "failed")
MARK_STATUSES = ("pending", "applied", "rejected")
BASELINE_KINDS = ("m_env", "m_true")
BRANCH_KINDS = ("fork", "revert")
# Runs can be deleted: SQLite would hand a deleted row's id (max + 1) to the next row, and with it a
# deleted run's artifact directory or an iteration's cache key. AUTOINCREMENT (migration 0002) never
# reuses one, like PostgreSQL's sequences.
NEVER_REUSE_IDS = {"sqlite_autoincrement": True}


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC datetime on every backend (SQLite stores naive UTC)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is not None and value.tzinfo is not None:
            value = value.astimezone(timezone.utc)
            if dialect.name == "sqlite":
                value = value.replace(tzinfo=None)
        return value

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value


def utcnow() -> datetime:
    """Timezone-aware current time (UTC)."""
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSONType, list[Any]: JSONType}


class User(Base):
    """A person or script using the API. Tokens are stored as HMAC-SHA256 digests only."""

    __tablename__ = "users"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    token_hash: Mapped[str | None] = mapped_column(String(64), unique=True, nullable=True)
    is_local: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Run(Base):
    """One ITERS run: environment, ITERS and DQN parameters, seed and lifecycle status."""

    __tablename__ = "runs"
    __table_args__ = (Index("ix_runs_owner_id_id", "owner_id", "id"), NEVER_REUSE_IDS)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    owner_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(200), default="")
    env: Mapped[str] = mapped_column(String(100))
    env_kwargs: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})
    k: Mapped[int] = mapped_column(Integer)
    n: Mapped[int] = mapped_column(Integer)
    m: Mapped[int] = mapped_column(Integer)
    l: Mapped[int] = mapped_column(Integer)  # noqa: E741 - the paper's name
    p: Mapped[int] = mapped_column(Integer)
    lmbda: Mapped[float] = mapped_column(Float)
    dqn: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})
    seed: Mapped[int] = mapped_column(Integer, default=0)
    auto: Mapped[bool] = mapped_column(Boolean, default=False)
    # which of the env's built-in simulated users answers an auto run (TaskSpec.user)
    simulated_user: Mapped[str] = mapped_column(String(100), default="default", server_default="default")
    evaluate_baselines: Mapped[bool] = mapped_column(Boolean, default=False)
    # every parameter the run trains with, resolved (iters.core.params.RunParams); the worker reads them
    # from here alone. The columns above repeat some of them for queries and older readers.
    params: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})
    # a branch: a fork of the parent at ``forked_from_iteration`` (its history up to there copied) or,
    # with branch_kind "revert", the parent's later iterations kept when the parent went back there
    parent_run_id: Mapped[int | None] = mapped_column(
        ForeignKey("runs.id", ondelete="SET NULL", name="fk_runs_parent_run_id_runs"), nullable=True,
        index=True)
    forked_from_iteration: Mapped[int | None] = mapped_column(Integer, nullable=True)
    branch_kind: Mapped[str | None] = mapped_column(String(16), nullable=True)
    status: Mapped[str] = mapped_column(String(32), default="queued")
    current_iteration: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(
        UTCDateTime(), default=utcnow, onupdate=utcnow
    )

    owner: Mapped[User] = relationship()
    iterations: Mapped[list["Iteration"]] = relationship(
        back_populates="run", cascade="all, delete-orphan", order_by="Iteration.index"
    )


class Iteration(Base):
    """One ITERS iteration of a run (1-based), with the worker's claim on its current phase."""

    __tablename__ = "iterations"
    __table_args__ = (UniqueConstraint("run_id", "index", name="uq_iterations_run_index"), NEVER_REUSE_IDS)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    index: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(32), default="training")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    steps_done: Mapped[int] = mapped_column(Integer, default=0)
    metrics: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})
    timings: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})
    # Bumped whenever the stored trajectories change (summary saved, shaping added): cache key.
    summary_version: Mapped[int] = mapped_column(Integer, default=0)
    # Worker claim on (run, iteration, phase) and the protocol's control state (iters.store.claims): the
    # log of every claim, the phases that finished, the recovery sweep's re-enqueues by task, and when a
    # phase task for the iteration could not be sent (the broker was down; cleared once it is sent).
    claim_phase: Mapped[str | None] = mapped_column(String(32), nullable=True)
    claimed_by: Mapped[str | None] = mapped_column(String(200), nullable=True)
    claims: Mapped[list[Any]] = mapped_column(default=lambda: [])
    phases_done: Mapped[list[Any]] = mapped_column(default=lambda: [])
    requeued: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})
    claimed_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    enqueue_failed_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    last_error: Mapped[str | None] = mapped_column(Text, nullable=True)
    submitted_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(
        UTCDateTime(), default=utcnow, onupdate=utcnow
    )

    run: Mapped[Run] = relationship(back_populates="iterations")
    trajectories: Mapped[list["TrajectoryRow"]] = relationship(
        back_populates="iteration", cascade="all, delete-orphan", order_by="TrajectoryRow.rank"
    )
    marks: Mapped[list["Mark"]] = relationship(
        back_populates="iteration", cascade="all, delete-orphan", order_by="Mark.id"
    )


class TrajectoryRow(Base):
    """One summary trajectory of an iteration (rank 0 = best by training reward).

    ``steps`` holds one dict per action: features (name -> value of the state before the action),
    action, action_name, env_reward, true_reward, train_reward, shaping (or null) and frame.
    ``final`` holds the features and frame of the state after the last action.
    """

    __tablename__ = "trajectories"
    __table_args__ = (UniqueConstraint("iteration_id", "rank", name="uq_trajectories_iteration_rank"),
                      NEVER_REUSE_IDS)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    iteration_id: Mapped[int] = mapped_column(
        ForeignKey("iterations.id", ondelete="CASCADE"), index=True
    )
    rank: Mapped[int] = mapped_column(Integer)
    # null when not finite (a diverged custom env or R_s): JSON and SQLite cannot hold NaN
    env_return: Mapped[float | None] = mapped_column(Float, nullable=True)
    true_return: Mapped[float | None] = mapped_column(Float, nullable=True)
    train_return: Mapped[float | None] = mapped_column(Float, nullable=True)
    length: Mapped[int] = mapped_column(Integer)
    steps: Mapped[list[Any]] = mapped_column(default=lambda: [])
    final: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})
    metrics: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})

    iteration: Mapped[Iteration] = relationship(back_populates="trajectories")


class Mark(Base):
    """A marked inclusive step range of one trajectory with its explanation (feature|action|rule)."""

    __tablename__ = "marks"
    __table_args__ = (Index("uq_marks_iteration_idempotency_key", "iteration_id", "idempotency_key", unique=True),
                      NEVER_REUSE_IDS)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    iteration_id: Mapped[int] = mapped_column(
        ForeignKey("iterations.id", ondelete="CASCADE"), index=True
    )
    trajectory_id: Mapped[int] = mapped_column(ForeignKey("trajectories.id", ondelete="CASCADE"))
    start_step: Mapped[int] = mapped_column(Integer)
    end_step: Mapped[int] = mapped_column(Integer)
    explanation: Mapped[dict[str, Any]] = mapped_column()
    author_id: Mapped[int | None] = mapped_column(
        ForeignKey("users.id", ondelete="SET NULL"), nullable=True
    )
    # pending (not used yet), applied (learned from), rejected (the worker could not use it: ``reason``)
    status: Mapped[str] = mapped_column(String(16), default="pending", server_default="pending")
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    # the client's Idempotency-Key of the POST that made the mark, with a digest of its body: a retry
    # of that request returns this mark (unique per iteration; null without a key)
    idempotency_key: Mapped[str | None] = mapped_column(String(200), nullable=True)
    idempotency_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(
        UTCDateTime(), default=utcnow, onupdate=utcnow
    )

    iteration: Mapped[Iteration] = relationship(back_populates="marks")
    trajectory: Mapped[TrajectoryRow] = relationship()


class Baseline(Base):
    """Cached evaluation of a baseline policy (M_env on R_env, M_true on R_true) per config and seed."""

    __tablename__ = "baselines"
    __table_args__ = (
        UniqueConstraint("env", "config_hash", "seed", "kind", name="uq_baselines_key"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    env: Mapped[str] = mapped_column(String(100))
    config_hash: Mapped[str] = mapped_column(String(64))
    seed: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(16))
    metrics: Mapped[dict[str, Any]] = mapped_column(default=lambda: {})
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
