import type { EnvInfo, Explanation, ExplanationKind, RuleValidation } from "../api/types";
import { RuleInput, type RuleState } from "./RuleInput";

/** What the user is typing; all three kinds are kept so switching kinds loses nothing. */
export interface ExplanationDraft {
  kind: ExplanationKind;
  features: string[];
  rule: string;
}

export const emptyDraft = (kinds: ExplanationKind[] = ["feature", "action", "rule"]): ExplanationDraft => ({
  kind: kinds[0] ?? "action",
  features: [],
  rule: "",
});

export function draftFromExplanation(e: Explanation, prev?: ExplanationDraft): ExplanationDraft {
  const base = prev ?? emptyDraft();
  if (e.kind === "feature") return { ...base, kind: "feature", features: [...e.features] };
  if (e.kind === "rule") return { ...base, kind: "rule", rule: e.rule };
  return { ...base, kind: "action" };
}

export function toExplanation(d: ExplanationDraft): Explanation {
  if (d.kind === "feature") return { kind: "feature", features: d.features };
  if (d.kind === "rule") return { kind: "rule", rule: d.rule.trim() };
  return { kind: "action" };
}

/** Why the draft cannot be saved yet, or null when it can. */
export function draftProblem(d: ExplanationDraft, rule: RuleState): string | null {
  if (d.kind === "feature" && d.features.length === 0) return "Choose at least one feature.";
  if (d.kind === "rule") {
    if (!d.rule.trim()) return "Type a rule.";
    if (rule.state === "invalid") return "Fix the rule first.";
    if (rule.state === "checking") return "Checking the rule…";
  }
  return null;
}

export function describeExplanation(e: Explanation): string {
  if (e.kind === "feature") return `feature: ${e.features.join(", ")}`;
  if (e.kind === "rule") return `rule: ${e.rule}`;
  return "the actions";
}

const KIND_LABEL: Record<ExplanationKind, string> = {
  feature: "A feature",
  action: "The actions",
  rule: "A rule",
};

export interface ExplanationEditorProps {
  env: Pick<EnvInfo, "features" | "actions" | "explanation_kinds">;
  draft: ExplanationDraft;
  onChange: (d: ExplanationDraft) => void;
  validateRule: (rule: string, signal: AbortSignal) => Promise<RuleValidation>;
  onRuleState?: (s: RuleState) => void;
  /** the actions of the selected range, shown for the action explanation */
  selectedActions?: string[];
  /** the run's l (rule windows) */
  l?: number;
  disabled?: boolean;
}

/** Choose why the marked behaviour is unwanted: feature(s), the actions, or a rule. */
export function ExplanationEditor({ env, draft, onChange, validateRule, onRuleState, selectedActions, l, disabled }: ExplanationEditorProps) {
  const kinds = env.explanation_kinds.length ? env.explanation_kinds : (["feature", "action", "rule"] as ExplanationKind[]);
  const toggleFeature = (name: string) => {
    const has = draft.features.includes(name);
    onChange({ ...draft, features: has ? draft.features.filter((f) => f !== name) : [...draft.features, name] });
  };
  return (
    <fieldset className="explanation-editor" disabled={disabled}>
      <legend>Why is it unwanted?</legend>
      <div className="segmented" role="radiogroup" aria-label="Explanation kind">
        {kinds.map((k) => (
          <label key={k} className={"seg" + (draft.kind === k ? " active" : "")}>
            <input
              type="radio"
              name="explanation-kind"
              value={k}
              checked={draft.kind === k}
              onChange={() => onChange({ ...draft, kind: k })}
            />
            {KIND_LABEL[k]}
          </label>
        ))}
      </div>
      {draft.kind === "feature" && (
        <div className="feature-pick" role="group" aria-label="Features">
          {env.features.map((f) => (
            <label key={f.name} className={"check" + (draft.features.includes(f.name) ? " on" : "")} title={f.description}>
              <input
                type="checkbox"
                checked={draft.features.includes(f.name)}
                onChange={() => toggleFeature(f.name)}
              />
              <span className="mono">{f.name}</span>
            </label>
          ))}
          {draft.features.length === 0 && <p className="hint">Pick the feature(s) whose values are the problem.</p>}
        </div>
      )}
      {draft.kind === "action" && (
        <p className="hint" data-testid="action-hint">
          The actions taken in the range are the problem
          {selectedActions && selectedActions.length > 0 ? (
            <>
              : <span className="mono">{selectedActions.join(" → ")}</span>
            </>
          ) : (
            "."
          )}
        </p>
      )}
      {draft.kind === "rule" && (
        <RuleInput
          value={draft.rule}
          onChange={(rule) => onChange({ ...draft, rule })}
          validate={validateRule}
          onState={onRuleState}
          fields={env.features.map((f) => f.name)}
          actions={env.actions}
          l={l}
          disabled={disabled}
        />
      )}
    </fieldset>
  );
}
