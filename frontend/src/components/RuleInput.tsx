import { useEffect, useRef, useState } from "react";
import type { RuleValidation } from "../api/types";
import { errorText } from "../api/errors";

export type RuleState =
  | { state: "empty" }
  | { state: "checking" }
  | { state: "valid"; matches: number[] | null }
  | { state: "invalid"; message: string; column: number | null }
  | { state: "unreachable"; message: string };

export interface RuleInputProps {
  value: string;
  onChange: (rule: string) => void;
  validate: (rule: string, signal: AbortSignal) => Promise<RuleValidation>;
  onState?: (s: RuleState) => void;
  fields?: string[];
  debounceMs?: number;
  disabled?: boolean;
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
export function RuleValidationDisplay({ rule, state }: { rule: string; state: RuleState }) {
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
            ? ` · matches ${state.matches.length} step${state.matches.length === 1 ? "" : "s"} (highlighted on the timeline)`
            : " · matches no step of this trajectory"
          : ""}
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
export function RuleInput({ value, onChange, validate, onState, fields = [], debounceMs = 250, disabled }: RuleInputProps) {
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
          if (v.valid) set({ state: "valid", matches: v.matching_steps ?? null });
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
        placeholder="COUNT(action > 0) > 5"
        value={value}
        spellCheck={false}
        autoComplete="off"
        disabled={disabled}
        onChange={(e) => onChange(e.target.value)}
      />
      <RuleValidationDisplay rule={value} state={state} />
      {fields.length > 0 && (
        <div className="chips" aria-label="Insert a field">
          {["COUNT(", "SUM(", "MEAN(", "prev(", "delta(", "action", ...fields].map((f) => (
            <button type="button" key={f} className="chip" onClick={() => insert(f)} disabled={disabled}>
              {f}
            </button>
          ))}
        </div>
      )}
    </div>
  );
}
