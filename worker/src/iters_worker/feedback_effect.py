"""What one iteration's feedback did to the shaping: λ·R_s per step before and after the R_s refit.

``before`` and ``after`` hold one list of per-step λ·Σ_L R_s per summary trajectory (by rank), under
the R_s the iteration trained with and the one refitted from its marks; ``None`` (no R_s yet) is zero
at every step. Both are computed on the same windows (same padding draws), so their difference is what
the refit changed. Stored in ``iterations.metrics["feedback"]`` (``mark_effects``, ``effect``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

PerStep = Sequence[Sequence[float]] | None


@dataclass(frozen=True)
class MarkedRange:
    """A mark as the effect needs it: its id, its trajectory's rank and its inclusive step range."""

    mark_id: int
    rank: int
    start: int
    end: int


def _at(values: PerStep, rank: int, t: int) -> float:
    if values is None or rank >= len(values) or t >= len(values[rank]):
        return 0.0
    v = values[rank][t]
    return float(v) if v is not None and math.isfinite(v) else 0.0


def _mean(xs: list[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def mark_effects(marks: Sequence[MarkedRange], before: PerStep, after: PerStep) -> list[dict[str, Any]]:
    """Per mark: Σ λ·R_s over its steps before and after the refit, and the number of steps."""
    out = []
    for m in marks:
        steps = range(m.start, m.end + 1)
        b = sum(_at(before, m.rank, t) for t in steps)
        a = sum(_at(after, m.rank, t) for t in steps)
        out.append({"mark_id": m.mark_id, "rank": m.rank, "start": m.start, "end": m.end, "steps": len(steps),
                    "before": b, "after": a, "change": a - b})
    return out


def iteration_effect(env_rewards: Sequence[Sequence[float | None]], marks: Sequence[MarkedRange],
                     before: PerStep, after: PerStep) -> dict[str, Any]:
    """Mean λ·R_s per marked and per unmarked step of the summary, before and after the refit, and the
    mean shaped return (Σ R_env + λ·R_s) of the summary trajectories under each R_s."""
    marked = {(m.rank, t) for m in marks for t in range(m.start, m.end + 1)}
    mb, ma, ub, ua, rb, ra = [], [], [], [], [], []
    for rank, rewards in enumerate(env_rewards):
        env = sum(float(r) for r in rewards if r is not None and math.isfinite(r))
        sb = sa = 0.0
        for t in range(len(rewards)):
            b, a = _at(before, rank, t), _at(after, rank, t)
            sb, sa = sb + b, sa + a
            (mb if (rank, t) in marked else ub).append(b)
            (ma if (rank, t) in marked else ua).append(a)
        rb.append(env + sb)
        ra.append(env + sa)
    return {"marked_steps": len(mb), "unmarked_steps": len(ub),
            "marked_before": _mean(mb), "marked_after": _mean(ma),
            "unmarked_before": _mean(ub), "unmarked_after": _mean(ua),
            "shaped_return_before": _mean(rb), "shaped_return_after": _mean(ra)}
