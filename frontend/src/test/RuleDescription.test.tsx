import { fireEvent, render, screen, waitFor } from "@testing-library/react";
import { useState } from "react";
import { describe, expect, it, vi } from "vitest";
import type { RuleValidation } from "../api/types";
import { RuleInput, type RuleState } from "../components/RuleInput";

const SENTENCE = "In a window of up to 5 consecutive steps, the action is turn on at least 3 steps.";

function H({ validate, onState }: { validate: (r: string, s: AbortSignal) => Promise<RuleValidation>; onState?: (s: RuleState) => void }) {
  const [v, setV] = useState("COUNT(action == turn) >= 3");
  return <RuleInput value={v} onChange={setV} validate={validate} onState={onState} actions={["forward", "turn"]} l={5} debounceMs={5} />;
}

describe("the sentence of what a rule matches", () => {
  it("shows the API's sentence under a valid rule, with the match count, in the status region", async () => {
    const validate = vi.fn(async (rule: string): Promise<RuleValidation> =>
      rule.includes("turn")
        ? { valid: true, matching_steps: [2, 3, 4], description: SENTENCE }
        : { valid: false, error: { message: "unknown name 'jump'", column: 17 } },
    );
    const states: RuleState[] = [];
    render(<H validate={validate} onState={(s) => states.push(s)} />);
    const sentence = await screen.findByTestId("rule-description");
    expect(sentence).toHaveTextContent(SENTENCE);
    const status = screen.getByRole("status");
    expect(status).toContainElement(sentence);
    expect(status).toHaveTextContent("holds on 3 steps of this trajectory");
    expect(states.at(-1)).toEqual({ state: "valid", matches: [2, 3, 4], description: SENTENCE });

    fireEvent.change(screen.getByLabelText("Rule"), { target: { value: "COUNT(action == jump) >= 3" } });
    await screen.findByTestId("rule-error");
    expect(screen.queryByTestId("rule-description")).not.toBeInTheDocument();
  });

  it("shows no sentence when the answer has none", async () => {
    render(<H validate={vi.fn(async () => ({ valid: true, matching_steps: null, description: null }))} />);
    await waitFor(() => expect(screen.getByTestId("rule-valid")).toHaveTextContent("Valid rule"));
    expect(screen.queryByTestId("rule-description")).not.toBeInTheDocument();
  });
});
