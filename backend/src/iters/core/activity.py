"""What a run is doing while one waits: the phases the worker reports, with the unit of their figures
and a label to show (no torch; read by the worker and the API)."""
from __future__ import annotations

#: phase -> (unit of done/total, what it is doing)
PHASES: dict[str, tuple[str, str]] = {
    "b0_policy": ("steps", "training M_env, whose episodes fill B⁽⁰⁾"),
    "b0": ("episodes", "building B⁽⁰⁾"),
    "baselines": ("steps", "training the M_env / M_true baselines"),
    "training": ("steps", "training"),
    "summary": ("episodes", "unrolling the summary"),
    "evaluating": ("episodes", "evaluating"),
    "augmenting": ("marks", "augmenting the marks"),
    "fitting": ("epochs", "fitting R_s"),
}


def unit(phase: str) -> str:
    return PHASES.get(phase, ("", phase))[0]


def label(phase: str) -> str:
    return PHASES.get(phase, ("", phase.replace("_", " ")))[1]
