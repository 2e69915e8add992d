import type { EnvInfo, NewMark, RuleValidation } from "../api/types";
import { rangeLength, type StepRange } from "../lib/range";
import { AugmentationPreview } from "./AugmentationPreview";
import { ExplanationEditor, type ExplanationDraft } from "./ExplanationEditor";
import type { RuleState } from "./RuleInput";
import { ErrorNote } from "./StatusBadge";

export interface MarkPanelProps {
  env: EnvInfo;
  trajectoryRank: number;
  selection: StepRange | null;
  l: number;
  draft: ExplanationDraft;
  onDraft: (d: ExplanationDraft) => void;
  validateRule: (rule: string, signal: AbortSignal) => Promise<RuleValidation>;
  onRuleState: (s: RuleState) => void;
  selectedActions: string[];
  /** the number of the mark being edited in place (1-based, as in the list), or null for a new one */
  editingNumber: number | null;
  /** why nothing can be changed (run stopped or finished, iteration submitted…), or null */
  readOnly: string | null;
  problem: string | null;
  busy: boolean;
  error: string | null;
  onDismissError: () => void;
  notice: string | null;
  onSave: () => void;
  onCancelEdit: () => void;
  onRemove: () => void;
  canUndo: boolean;
  canRedo: boolean;
  onUndo: () => void;
  onRedo: () => void;
  /** what "Preview augmentation" sends: the drafted mark (null while it is not complete) */
  preview?: { runId: number; iteration: number; mark: NewMark | null };
}

/** Mark a range: the range, why it is unwanted, Add (or Update the selected mark), Remove, Undo/Redo. */
export function MarkPanel(p: MarkPanelProps) {
  const editing = p.editingNumber !== null;
  const disabled = !!p.readOnly;
  return (
    <section className={"card mark-editor" + (editing ? " editing" : "")} aria-label="Mark editor" data-testid="mark-panel">
      <div className="mark-editor-head">
        <h3>{editing ? `Edit mark ${p.editingNumber}` : "New mark"}</h3>
        <span className="undo-tools">
          <button type="button" className="btn ghost small" onClick={p.onUndo} disabled={disabled || !p.canUndo} title="Undo the last mark change (Ctrl+Z)" data-testid="undo">
            Undo
          </button>
          <button type="button" className="btn ghost small" onClick={p.onRedo} disabled={disabled || !p.canRedo} title="Redo (Ctrl+Shift+Z)" data-testid="redo">
            Redo
          </button>
        </span>
      </div>
      {p.readOnly && (
        <p className="hint warn" role="note" data-testid="read-only-reason">
          {p.readOnly}
        </p>
      )}
      <p className="mono small" data-testid="mark-range">
        {p.selection
          ? `Trajectory #${p.trajectoryRank + 1}, steps ${p.selection.start_step}–${p.selection.end_step} (${rangeLength(p.selection)} of ≤ ${p.l})`
          : "No range selected"}
      </p>
      <ExplanationEditor
        env={p.env}
        draft={p.draft}
        onChange={p.onDraft}
        validateRule={p.validateRule}
        onRuleState={p.onRuleState}
        selectedActions={p.selectedActions}
        l={p.l}
        disabled={disabled}
      />
      <ErrorNote error={p.error} onDismiss={p.onDismissError} />
      <div className="form-actions">
        <button
          type="button"
          className="btn primary"
          onClick={p.onSave}
          disabled={disabled || p.busy || !!p.problem}
          title={p.readOnly ?? p.problem ?? (editing ? "Save the changes (Enter)" : "Add the mark (Enter)")}
          data-testid="add-mark"
        >
          {p.busy ? "Saving…" : editing ? "Update mark" : "Add mark"}
        </button>
        {editing && !disabled && (
          <>
            <button type="button" className="btn ghost" onClick={p.onCancelEdit} title="Back to a new mark (Esc)">
              New mark
            </button>
            <button type="button" className="btn ghost danger-text" onClick={p.onRemove} title="Remove this mark (Delete)" data-testid="remove-selected">
              Remove
            </button>
          </>
        )}
        {p.problem && !disabled && <span className="hint">{p.problem}</span>}
      </div>
      {p.preview && !disabled && <AugmentationPreview runId={p.preview.runId} iteration={p.preview.iteration} mark={p.preview.mark} />}
      {p.notice && (
        <p className="notice" role="status" data-testid="notice">
          {p.notice}
        </p>
      )}
    </section>
  );
}
