"""Cached baseline evaluations (M_env, M_true) keyed by env, config hash, seed and kind."""
from __future__ import annotations

import hashlib
import json
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from iters.store.models import BASELINE_KINDS, Baseline


def config_hash(config: dict[str, Any]) -> str:
    """Stable SHA-256 of a JSON-able config (sorted keys)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def get_baseline(session: Session, env: str, cfg_hash: str, seed: int, kind: str) -> Baseline | None:
    """The cached baseline, or None."""
    return session.scalars(select(Baseline).where(
        Baseline.env == env, Baseline.config_hash == cfg_hash, Baseline.seed == seed, Baseline.kind == kind
    )).first()


def save_baseline(
    session: Session, env: str, cfg_hash: str, seed: int, kind: str, metrics: dict[str, Any],
    commit: bool = True,
) -> Baseline:
    """Insert or replace a baseline's metrics (safe under a concurrent insert)."""
    if kind not in BASELINE_KINDS:
        raise ValueError(f"unknown baseline kind {kind!r}; expected one of {BASELINE_KINDS}")
    from iters.store.iterations import _jsonable

    row = get_baseline(session, env, cfg_hash, seed, kind)
    if row is None:
        try:
            with session.begin_nested():
                row = Baseline(env=env, config_hash=cfg_hash, seed=seed, kind=kind, metrics=_jsonable(metrics))
                session.add(row)
        except IntegrityError:
            row = get_baseline(session, env, cfg_hash, seed, kind)
            assert row is not None
    row.metrics = _jsonable(metrics)
    session.flush()
    if commit:
        session.commit()
    return row


def baselines_for_env(session: Session, env: str, seed: int | None = None) -> list[Baseline]:
    """All cached baselines of an environment (optionally one seed)."""
    cond = [Baseline.env == env]
    if seed is not None:
        cond.append(Baseline.seed == seed)
    return list(session.scalars(select(Baseline).where(*cond).order_by(Baseline.id)))
