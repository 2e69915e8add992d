"""A run's feedback as a dataset: one row per mark with its explanation, the marked steps and the whole
trajectory they came from, as an Apache Arrow table written to Parquet (``pyarrow``; no torch).

Parquet loads into pandas (``pd.read_parquet``), HuggingFace ``datasets`` (``load_dataset("parquet",
data_files=...)``), polars or DuckDB. States are rows of ``feature_names`` (in the table's metadata and in
every row), actions are ids into ``action_names``.
"""
from __future__ import annotations

import io
import json
from collections.abc import Sequence
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from iters.store.models import Mark, TrajectoryRow

MEDIA_TYPE = "application/vnd.apache.parquet"
_STATES = pa.list_(pa.list_(pa.float64()))

SCHEMA = pa.schema([
    ("run_id", pa.int64()), ("env", pa.string()), ("iteration", pa.int32()), ("mark_id", pa.int64()),
    ("status", pa.string()), ("author", pa.string()), ("created_at", pa.timestamp("us", tz="UTC")),
    ("explanation_kind", pa.string()), ("explanation_features", pa.list_(pa.string())),
    ("explanation_rule", pa.string()), ("explanation", pa.string()),
    ("start_step", pa.int32()), ("end_step", pa.int32()),
    ("marked_states", _STATES), ("marked_actions", pa.list_(pa.int64())), ("marked_action_names", pa.list_(pa.string())),
    ("trajectory_id", pa.int64()), ("trajectory_rank", pa.int32()), ("trajectory_length", pa.int32()),
    ("trajectory_env_return", pa.float64()), ("trajectory_true_return", pa.float64()),
    ("trajectory_states", _STATES), ("trajectory_actions", pa.list_(pa.int64())),
    ("trajectory_env_rewards", pa.list_(pa.float64())),
    ("feature_names", pa.list_(pa.string())), ("action_names", pa.list_(pa.string())),
])


def _states(traj: TrajectoryRow, names: Sequence[str]) -> list[list[float | None]]:
    """The T+1 state rows of a stored trajectory (the state before each action, then the final one)."""
    rows = [[(st.get("features") or {}).get(n) for n in names] for st in traj.steps or []]
    final = (traj.final or {}).get("features")
    if final is not None:
        rows.append([final.get(n) for n in names])
    return rows


def feedback_table(run_id: int, env: str, feature_names: Sequence[str], action_names: Sequence[str],
                   marks: Sequence[tuple[Mark, int, int, str | None]], trajectories: dict[int, TrajectoryRow],
                   params: dict[str, Any]) -> pa.Table:
    """One row per mark (``marks``: mark, iteration index, trajectory rank, author name)."""
    names, actions = list(feature_names), list(action_names)
    cols: dict[str, list[Any]] = {f.name: [] for f in SCHEMA}
    for mark, index, rank, author in marks:
        traj = trajectories[mark.trajectory_id]
        states = _states(traj, names)
        acts = [int(st.get("action", -1)) for st in traj.steps or []]
        e = mark.explanation or {}
        marked = acts[mark.start_step:mark.end_step + 1]
        row = {
            "run_id": run_id, "env": env, "iteration": index, "mark_id": mark.id, "status": mark.status,
            "author": author, "created_at": mark.created_at,
            "explanation_kind": e.get("kind"), "explanation_features": list(e.get("features") or []),
            "explanation_rule": e.get("rule"), "explanation": json.dumps(e, sort_keys=True),
            "start_step": mark.start_step, "end_step": mark.end_step,
            "marked_states": states[mark.start_step:mark.end_step + 2], "marked_actions": marked,
            "marked_action_names": [actions[a] if 0 <= a < len(actions) else str(a) for a in marked],
            "trajectory_id": traj.id, "trajectory_rank": rank, "trajectory_length": traj.length,
            "trajectory_env_return": traj.env_return, "trajectory_true_return": traj.true_return,
            "trajectory_states": states, "trajectory_actions": acts,
            "trajectory_env_rewards": [st.get("env_reward") for st in traj.steps or []],
            "feature_names": names, "action_names": actions,
        }
        for key, value in row.items():
            cols[key].append(value)
    meta = {"iters.run_id": str(run_id), "iters.env": env, "iters.feature_names": json.dumps(names),
            "iters.action_names": json.dumps(actions), "iters.params": json.dumps(params, sort_keys=True, default=str)}
    return pa.table(cols, schema=SCHEMA.with_metadata(meta))


def parquet_bytes(table: pa.Table) -> bytes:
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()
