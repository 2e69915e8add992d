"""Preview of a drafted mark: the augmented windows it will add and what Algorithm 1 will re-count.

Computed in the API with the worker's own numpy code (:mod:`iters.core.augment_preview`; no torch), on the
trajectory rebuilt as the worker rebuilds it and the buffer the submit will update
(``feedback/iter_{i-1}/buffer.npz`` of the run directory). What R_s makes of the windows is known after the
refit: ``metrics.feedback.rs_augmented_per_mark`` of the iteration, per applied mark in id order.
"""
from __future__ import annotations

import logging

from fastapi import APIRouter
from sqlalchemy import select

from iters.api.deps import ReadSession, State, UserDep
from iters.api.errors import invalid, responses
from iters.api.routers.branches import run_dir
from iters.api.routers.common import IterIndex, RunId, owned_iteration
from iters.api.routers.marks import (_require_open, _trajectory, check_explanation, check_range,
                                     check_rule_holds)
from iters.api.schemas import BufferPreview, MarkIn, MarkPreviewOut, PreviewWindow
from iters.core.explanations import explanation_to_dict
from iters.store.models import TrajectoryRow

log = logging.getLogger("iters.api")
router = APIRouter(tags=["marks"])


def _kept(explanation: dict) -> list[str]:
    kind = explanation["kind"]
    return list(explanation["features"]) if kind == "feature" else [kind]


@router.post("/runs/{run_id}/iterations/{index}/marks/preview", response_model=MarkPreviewOut,
             responses=responses(409))
def preview_mark(run_id: RunId, index: IterIndex, body: MarkIn, state: State, session: ReadSession,
                 user: UserDep) -> MarkPreviewOut:
    """What this mark (not stored) will add when the feedback is submitted: a sample of its p augmented
    windows (decoded; the worker's own augmentation, whose random elements it draws from the iteration's
    seed), how many stored windows Algorithm 1 will re-count (M + 1) and the count M_A its windows get.

    The same checks as adding the mark (422 saying what to fix); 409 unless the iteration awaits feedback.
    """
    from iters.core.trajectory_record import trajectory_from_record
    from iters.core.augment import MarkRejected
    from iters.core.augment_preview import buffer_effect, preview_mark as augment_preview
    from iters.core.encoding import WindowCodec
    from iters.core.rules import RuleError

    run, it = owned_iteration(session, run_id, index, user.id)
    _require_open(run, it)
    traj = _trajectory(session, it, body.trajectory_id)
    check_range(run, traj, body.start_step, body.end_step)
    explanation = explanation_to_dict(body.explanation)
    task = state.catalog.get_task(run.env)
    if task is None:
        raise invalid(f"environment {run.env!r} is not available in the API, so its marks cannot be previewed",
                      field="explanation")
    check_explanation(task, explanation, state.catalog)
    check_rule_holds(session, task, (run.params or {}).get("rule_scope"), run.l, traj.id, body.start_step,
                     body.end_step, explanation, state.rule_checks)
    row = session.execute(select(TrajectoryRow.steps, TrajectoryRow.final)
                          .where(TrajectoryRow.id == traj.id)).one()
    params = run.params or {}
    codec = WindowCodec(task, run.l)
    expl = body.explanation
    scope = str(params.get("rule_scope") or task.defaults.get("rule_scope", "marked"))
    try:
        t = trajectory_from_record({"steps": row[0] or [], "final": row[1] or {}}, task.feature_names)
        aug, sample = augment_preview(t.states, t.actions, body.start_step, body.end_step, expl, codec, run.p,
                                      float(params.get("noise_std", 0.001)), scope, tuple(task.actions))
    except (MarkRejected, RuleError) as exc:
        raise invalid(f"the worker could not use this mark: {exc}", field="explanation") from None
    effect, note = None, None
    path = run_dir(state.settings, run.id) / "feedback" / f"iter_{index - 1}" / "buffer.npz"
    try:
        effect = buffer_effect(path, codec, aug.key_window, expl)
    except FileNotFoundError:
        note = "the feedback buffer is not readable from the API (not in its artifacts directory)"
    except (OSError, ValueError, KeyError) as exc:
        log.warning("run %s: cannot read %s for a preview: %s", run.id, path, exc)
        note = "the stored feedback buffer could not be read"
    return MarkPreviewOut(
        p=int(aug.windows.shape[0]), length=body.end_step - body.start_step + 1, kept=_kept(explanation),
        sample=[PreviewWindow.model_validate(w) for w in sample],
        buffer=BufferPreview(**effect.__dict__) if effect is not None else None, buffer_note=note,
        lmbda=float(run.lmbda))
