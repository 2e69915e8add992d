import { act, fireEvent, render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { useState } from "react";
import { describe, expect, it, vi } from "vitest";
import type { RuleValidation } from "../api/types";
import { ApiError } from "../api/errors";
import {
  draftProblem,
  emptyDraft,
  ExplanationEditor,
  toExplanation,
  type ExplanationDraft,
} from "../components/ExplanationEditor";
import { RuleInput, RuleValidationDisplay, type RuleState } from "../components/RuleInput";
import { gridEnv } from "./fixtures";

function Harness({ validate, onDraft, onRule }: { validate: (r: string, s: AbortSignal) => Promise<RuleValidation>; onDraft?: (d: ExplanationDraft) => void; onRule?: (s: RuleState) => void }) {
  const [d, setD] = useState<ExplanationDraft>(emptyDraft(gridEnv.explanation_kinds));
  return (
    <ExplanationEditor
      env={gridEnv}
      draft={d}
      onChange={(x) => {
        onDraft?.(x);
        setD(x);
      }}
      validateRule={validate}
      onRuleState={onRule}
      selectedActions={["turn", "turn", "forward"]}
    />
  );
}

describe("ExplanationEditor", () => {
  it("offers the env's features and builds a feature explanation", async () => {
    const user = userEvent.setup({ delay: null });
    let last: ExplanationDraft | null = null;
    render(<Harness validate={vi.fn()} onDraft={(d) => (last = d)} />);
    for (const f of gridEnv.features) expect(screen.getByLabelText(f.name)).toBeInTheDocument();
    expect(draftProblem(emptyDraft(), { state: "empty" })).toMatch(/at least one feature/);
    await user.click(screen.getByLabelText("agent_y"));
    await user.click(screen.getByLabelText("orient"));
    expect(toExplanation(last!)).toEqual({ kind: "feature", features: ["agent_y", "orient"] });
    await user.click(screen.getByLabelText("agent_y"));
    expect(toExplanation(last!)).toEqual({ kind: "feature", features: ["orient"] });
  });

  it("shows the selected actions for an action explanation", async () => {
    const user = userEvent.setup({ delay: null });
    let last: ExplanationDraft | null = null;
    render(<Harness validate={vi.fn()} onDraft={(d) => (last = d)} />);
    await user.click(screen.getByLabelText("The actions"));
    expect(screen.getByTestId("action-hint")).toHaveTextContent("turn → turn → forward");
    expect(toExplanation(last!)).toEqual({ kind: "action" });
  });

  it("keeps what was typed when switching kinds", async () => {
    const user = userEvent.setup({ delay: null });
    const validate = vi.fn(async () => ({ valid: true, matching_steps: [3] }));
    render(<Harness validate={validate} />);
    await user.click(screen.getByLabelText("agent_x"));
    await user.click(screen.getByLabelText("A rule"));
    await user.type(screen.getByLabelText("Rule"), "COUNT(action = 1) > 3");
    await user.click(screen.getByLabelText("A feature"));
    expect(screen.getByLabelText("agent_x")).toBeChecked();
    await user.click(screen.getByLabelText("A rule"));
    expect(screen.getByLabelText("Rule")).toHaveValue("COUNT(action = 1) > 3");
  });

  it("validates a rule live (debounced) and reports matching steps", async () => {
    const user = userEvent.setup({ delay: null });
    const validate = vi.fn(async (rule: string) =>
      rule.endsWith("3") ? { valid: true, matching_steps: [4, 5, 6] } : { valid: false, error: { message: "unexpected end", column: rule.length + 1 } },
    );
    const states: RuleState[] = [];
    render(<Harness validate={validate} onRule={(s) => states.push(s)} />);
    await user.click(screen.getByLabelText("A rule"));
    await user.type(screen.getByLabelText("Rule"), "COUNT(action = 1) > 3");
    await waitFor(() => expect(screen.getByTestId("rule-valid")).toHaveTextContent("holds on 3 steps of this trajectory"));
    // debounced: far fewer calls than keystrokes, and the last one is the full rule
    expect(validate.mock.calls.length).toBeLessThan(5);
    expect(validate.mock.calls.at(-1)![0]).toBe("COUNT(action = 1) > 3");
    expect(states.at(-1)).toEqual({ state: "valid", matches: [4, 5, 6] });
  });
});

describe("rule validation display", () => {
  it("puts the caret under the error column with the message below", () => {
    render(<RuleValidationDisplay rule="COUNT(speed > 1) > 2" state={{ state: "invalid", message: "unknown field 'speed'", column: 7 }} />);
    const caret = screen.getByTestId("rule-caret");
    expect(caret.dataset.column).toBe("7");
    expect(caret.textContent).toBe("      ^"); // 6 spaces, caret in column 7
    expect(screen.getByRole("alert")).toHaveTextContent("column 7: unknown field 'speed'");
  });

  it("shows an API error, an invalid rule from pos, and recovery", async () => {
    let respond: (v: RuleValidation) => void = () => {};
    const validate = vi.fn(
      (rule: string) =>
        new Promise<RuleValidation>((res, rej) => {
          if (rule === "boom") rej(new ApiError(0, "The server could not be reached."));
          else respond = res;
        }),
    );
    function H() {
      const [v, setV] = useState("COUNT(x) >");
      return <RuleInput value={v} onChange={setV} validate={validate} debounceMs={5} />;
    }
    render(<H />);
    await waitFor(() => expect(validate).toHaveBeenCalledTimes(1));
    expect(screen.getByTestId("rule-checking")).toBeInTheDocument();
    await act(async () => respond({ valid: false, error: { message: "expected a number", pos: 10 } }));
    expect(screen.getByTestId("rule-caret").dataset.column).toBe("11");
    expect(screen.getByLabelText("Rule")).toHaveAttribute("aria-invalid", "true");
    fireEvent.change(screen.getByLabelText("Rule"), { target: { value: "boom" } });
    await waitFor(() => expect(screen.getByRole("status")).toHaveTextContent("Could not check the rule"));
    // the text typed is still there
    expect(screen.getByLabelText("Rule")).toHaveValue("boom");
    fireEvent.change(screen.getByLabelText("Rule"), { target: { value: "" } });
    expect(screen.getByText(/Type a rule/)).toBeInTheDocument();
  });

  it("aborts stale validations so an old answer never overwrites a newer one", async () => {
    const signals: AbortSignal[] = [];
    const validate = vi.fn((_r: string, s: AbortSignal) => {
      signals.push(s);
      return new Promise<RuleValidation>(() => {});
    });
    function H() {
      const [v, setV] = useState("");
      return <RuleInput value={v} onChange={setV} validate={validate} debounceMs={1} />;
    }
    render(<H />);
    fireEvent.change(screen.getByLabelText("Rule"), { target: { value: "COUNT(" } });
    await waitFor(() => expect(validate).toHaveBeenCalledTimes(1));
    fireEvent.change(screen.getByLabelText("Rule"), { target: { value: "COUNT(action" } });
    await waitFor(() => expect(validate).toHaveBeenCalledTimes(2));
    expect(signals[0].aborted).toBe(true);
    expect(signals[1].aborted).toBe(false);
  });
});

describe("rule grammar help", () => {
  it("lists this env's features, actions as name = number, and the functions; an action chip inserts its name", async () => {
    const user = userEvent.setup({ delay: null });
    const onChange = vi.fn();
    render(<RuleInput value="" onChange={onChange} validate={async () => ({ valid: true })} fields={["agent_x", "orient"]} actions={["forward", "turn"]} l={5} />);
    const help = screen.getByTestId("rule-help");
    expect(screen.getByTestId("rule-help-actions")).toHaveTextContent("action, forward = 0, turn = 1");
    for (const f of ["COUNT", "SUM", "MEAN", "MIN", "MAX", "AND", "OR", "NOT", "prev", "delta"]) expect(help).toHaveTextContent(f);
    expect(help).toHaveTextContent("agent_x, orient");
    await user.click(screen.getByRole("button", { name: "turn = 1" }));
    expect(onChange).toHaveBeenCalledWith("turn");
    await user.click(screen.getByRole("button", { name: "MIN(" }));
    expect(onChange).toHaveBeenLastCalledWith("MIN(");
  });
});
