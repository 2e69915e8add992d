import type { Mark, Trajectory } from "../api/types";
import { fmtShaping, signed, type MarkEffect } from "../lib/feedbackEffect";
import { describeExplanation } from "./ExplanationEditor";
import { ErrorNote } from "./StatusBadge";

export interface MarkListProps {
  marks: Mark[];
  trajectories: Trajectory[];
  selectedId: number | null;
  /** after the refit: λ·R_s on each mark's steps before and after, by mark id */
  effects?: Map<number, MarkEffect>;
  editable: boolean;
  error?: string | null;
  onDismissError?: () => void;
  /** select the mark: it is shown on its trajectory and edited in place */
  onSelect: (m: Mark) => void;
  onRemove: (m: Mark) => void;
}

/** The iteration's marks, numbered; a click selects one (it is edited in the mark panel, never copied). */
export function MarkList({ marks, trajectories, selectedId, effects, editable, error, onDismissError, onSelect, onRemove }: MarkListProps) {
  return (
    <section className="card marks-list" aria-label="Marks">
      <h3>Marks ({marks.length})</h3>
      <ErrorNote error={error} onDismiss={onDismissError} />
      {marks.length === 0 && <p className="muted small">No marks yet. Submitting with none is fine: training simply continues.</p>}
      <ul data-testid="marks">
        {marks.map((m, i) => {
          const t = trajectories.find((x) => x.id === m.trajectory_id);
          const active = selectedId === m.id;
          const eff = effects?.get(m.id);
          return (
            <li key={m.id} className={"mark-item" + (active ? " active" : "")} data-mark-id={m.id}>
              <button type="button" className="mark-body" onClick={() => onSelect(m)} aria-pressed={active} data-review-keys="true">
                <span className="mono small">
                  Mark {i + 1} · trajectory #{t ? t.rank + 1 : "?"} · steps {m.start_step}–{m.end_step}
                </span>
                <span className="small">{describeExplanation(m.explanation)}</span>
                {eff && (
                  <span className="small mono mark-effect" data-testid="mark-effect" title="Σ λ·R_s over the marked steps: under the R_s the iteration trained with → under the one refitted from the marks">
                    λ·R_s on these {eff.steps} steps: {fmtShaping(eff.before)} → {fmtShaping(eff.after)} ({signed(eff.after - eff.before, 3)})
                  </span>
                )}
                {m.status === "rejected" && (
                  <span className="small danger-text" role="note" data-testid="mark-rejected">
                    Not used: {m.reason}. Edit or remove this mark, then submit again.
                  </span>
                )}
              </button>
              {editable && (
                <span className="mark-tools">
                  <button type="button" className="btn ghost small" onClick={() => onSelect(m)}>
                    Edit
                  </button>
                  <button
                    type="button"
                    className="btn ghost small danger-text"
                    onClick={() => onRemove(m)}
                    aria-label={`Remove mark ${m.start_step}–${m.end_step}`}
                  >
                    Remove
                  </button>
                </span>
              )}
            </li>
          );
        })}
      </ul>
    </section>
  );
}
