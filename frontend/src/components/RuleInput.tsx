import { useEffect, useRef, useState } from "react";
import type { RuleValidation } from "../api/types";
import { errorText } from "../api/errors";

export type RuleState =
  | { state: "empty" }
  | { state: "checking" }
  | { state: "valid"; matches: number[] | null; description?: string }
  | { state: "invalid"; message: string; column: number | null }
  | { state: "unreachable"; message: string };

export interface RuleInputProps {
  value: string;
  onChange: (rule: string) => void;
  validate: (rule: string, signal: AbortSignal) => Promise<RuleValidation>;
  onState?: (s: RuleState) => void;
  fields?: string[];
  /** the env's action names, in order (a rule may write the name or the number) */
  actions?: string[];
  /** the run's l: the length of the windows a rule is checked on */
  l?: number;
  debounceMs?: number;
  disabled?: boolean;
}

export const RULE_FUNCTIONS: { name: string; insert: string; help: string }[] = [
  { name: "COUNT", insert: "COUNT(", help: "COUNT(c) op n — the number of steps of the window where c holds" },
  { name: "SUM", insert: "SUM(", help: "SUM(x) op n — the sum over the window's steps (a condition counts 1)" },
  { name: "MEAN", insert: "MEAN(", help: "MEAN(x) op n — the mean over the steps (of a condition: the fraction)" },
  { name: "MIN", insert: "MIN(", help: "MIN(x) op n — the smallest value in the window" },
  { name: "MAX", insert: "MAX(", help: "MAX(x) op n — the largest value in the window" },
  { name: "prev", insert: "prev(", help: "prev(x) — x at the step before (undefined at the window's first step)" },
  { name: "delta", insert: "delta(", help: "delta(x) — x minus prev(x)" },
  { name: "AND", insert: " AND ", help: "c AND d — both hold (also between whole conditions)" },
  { name: "OR", insert: " OR ", help: "c OR d — either holds" },
  { name: "NOT", insert: "NOT ", help: "NOT c — c does not hold" },
];

/** What the rule language offers for this env: features, actions (name = number), functions. */
export function RuleHelp({ fields, actions, l }: { fields: string[]; actions: string[]; l?: number }) {
  return (
    <details className="rule-help" data-testid="rule-help">
      <summary>Rule grammar</summary>
      <p className="small">
        A rule is one or more conditions <code>FUNCTION(expression) op number</code> joined by AND, OR, NOT; comparisons
        are <code>== != &lt; &lt;= &gt; &gt;=</code> (<code>=</code> is <code>==</code>), arithmetic <code>+ - * /</code>. It is
        checked on the marked steps (and on windows of {l ? `${l}` : "l"} steps when it is matched against a trajectory).
      </p>
      <dl className="small">
        <dt>features</dt>
        <dd className="mono">{fields.join(", ") || "none"}</dd>
        <dt>actions</dt>
        <dd className="mono" data-testid="rule-help-actions">
          action, {actions.map((a, i) => `${a} = ${i}`).join(", ")}
        </dd>
        <dt>functions</dt>
        <dd>
          <ul className="rule-fns">
            {RULE_FUNCTIONS.map((f) => (
              <li key={f.name} className="mono">
                {f.help}
              </li>
            ))}
          </ul>
        </dd>
        <dt>examples</dt>
        <dd className="mono">
          COUNT(action == {actions[1] ?? actions[0] ?? 1}) &gt;= 3{fields[0] ? ` · MAX(${fields[0]}) > 2 AND MIN(${fields[0]}) < 1` : ""}
        </dd>
      </dl>
    </details>
  );
}

/** 1-based column of an error (from `column`, else from the 0-based `pos`), or null. */
export function errorColumn(v: RuleValidation): number | null {
  const e = v.error;
  if (!e) return null;
  if (typeof e.column === "number" && e.column > 0) return e.column;
  if (typeof e.pos === "number" && e.pos >= 0) return e.pos + 1;
  return null;
}

/** Shows the rule with a caret under the error column and the message right under it. */
export function RuleValidationDisplay({ rule, state, l }: { rule: string; state: RuleState; l?: number }) {
  if (state.state === "empty")
    return <div className="rule-status muted">Type a rule, e.g. <code>COUNT(action &gt; 0) &gt; 5</code></div>;
  if (state.state === "checking") return <div className="rule-status muted" data-testid="rule-checking">Checking…</div>;
  if (state.state === "unreachable")
    return (
      <div className="rule-status warn" role="status">
        Could not check the rule: {state.message}
      </div>
    );
  if (state.state === "valid")
    return (
      <div className="rule-status ok" data-testid="rule-valid" role="status">
        ✓ Valid rule
        {state.matches
          ? state.matches.length
            ? ` · holds on ${state.matches.length} step${state.matches.length === 1 ? "" : "s"} of this trajectory (highlighted on the timeline): each lies in a window of ${l ?? "l"} consecutive steps where the rule holds`
            : ` · holds in no window of ${l ?? "l"} consecutive steps of this trajectory`
          : ""}
        {state.description && (
          <div className="rule-description" data-testid="rule-description">
            {state.description}
          </div>
        )}
      </div>
    );
  const col = state.column;
  return (
    <div className="rule-error" role="alert" data-testid="rule-error">
      {col !== null && (
        <pre className="rule-echo" aria-hidden="true">
          <span>{rule}</span>
          {"\n"}
          <span className="caret" data-testid="rule-caret" data-column={col}>
            {" ".repeat(Math.max(0, col - 1))}^
          </span>
        </pre>
      )}
      <div className="rule-message" style={col !== null ? { paddingLeft: `${Math.max(0, col - 1)}ch` } : undefined}>
        {col !== null && <span className="rule-col">column {col}: </span>}
        {state.message}
      </div>
    </div>
  );
}

/** A rule editor that validates as you type (debounced), aborting stale requests. */
export function RuleInput({ value, onChange, validate, onState, fields = [], actions = [], l, debounceMs = 250, disabled }: RuleInputProps) {
  const [state, setState] = useState<RuleState>({ state: value.trim() ? "checking" : "empty" });
  const inputRef = useRef<HTMLInputElement>(null);
  const onStateRef = useRef(onState);
  onStateRef.current = onState;
  const validateRef = useRef(validate);
  validateRef.current = validate;

  useEffect(() => {
    const set = (s: RuleState) => {
      setState(s);
      onStateRef.current?.(s);
    };
    if (!value.trim()) {
      set({ state: "empty" });
      return;
    }
    set({ state: "checking" });
    const ctrl = new AbortController();
    const t = setTimeout(() => {
      validateRef
        .current(value, ctrl.signal)
        .then((v) => {
          if (ctrl.signal.aborted) return;
          if (v.valid) set({ state: "valid", matches: v.matching_steps ?? null, description: v.description ?? undefined });
          else set({ state: "invalid", message: v.error?.message ?? "This rule is not valid.", column: errorColumn(v) });
        })
        .catch((e) => {
          if (ctrl.signal.aborted || (e as Error)?.name === "AbortError") return;
          set({ state: "unreachable", message: errorText(e) });
        });
    }, debounceMs);
    return () => {
      ctrl.abort();
      clearTimeout(t);
    };
  }, [value, debounceMs]);

  const insert = (text: string) => {
    const el = inputRef.current;
    const at = el?.selectionStart ?? value.length;
    const end = el?.selectionEnd ?? at;
    const next = value.slice(0, at) + text + value.slice(end);
    onChange(next);
    requestAnimationFrame(() => {
      el?.focus();
      el?.setSelectionRange(at + text.length, at + text.length);
    });
  };

  return (
    <div className="rule-input">
      <input
        ref={inputRef}
        type="text"
        className={"input mono" + (state.state === "invalid" ? " invalid" : state.state === "valid" ? " valid" : "")}
        aria-label="Rule"
        aria-invalid={state.state === "invalid"}
        placeholder={actions[1] ? `COUNT(action == ${actions[1]}) > 2` : "COUNT(action > 0) > 5"}
        value={value}
        spellCheck={false}
        autoComplete="off"
        disabled={disabled}
        onChange={(e) => onChange(e.target.value)}
      />
      <RuleValidationDisplay rule={value} state={state} l={l} />
      {fields.length > 0 && (
        <div className="chips" aria-label="Insert a field">
          {[...RULE_FUNCTIONS.map((f) => f.insert), "action", ...fields].map((f) => (
            <button type="button" key={f} className="chip" onClick={() => insert(f)} disabled={disabled} title={RULE_FUNCTIONS.find((x) => x.insert === f)?.help}>
              {f.trim()}
            </button>
          ))}
          {actions.map((a, i) => (
            <button type="button" key={`a-${a}`} className="chip action-chip" onClick={() => insert(a)} disabled={disabled} title={`action ${a} = ${i}`}>
              {a} = {i}
            </button>
          ))}
        </div>
      )}
      <RuleHelp fields={fields} actions={actions} l={l} />
    </div>
  );
}
