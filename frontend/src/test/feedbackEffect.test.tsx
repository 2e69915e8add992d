import { render, screen } from "@testing-library/react";
import { describe, expect, it } from "vitest";
import { FeedbackChart } from "../components/FeedbackChart";
import { iterationEffects, markEffects, shapedReturn, signed } from "../lib/feedbackEffect";
import { iteration, makeTrajectory } from "./fixtures";

const effect = { marked_steps: 3, unmarked_steps: 9, marked_before: 0, marked_after: -0.4, unmarked_before: 0, unmarked_after: -0.05, shaped_return_before: -10, shaped_return_after: -11.5 };

describe("feedback effect", () => {
  it("reads the change per mark and per iteration from the iteration's feedback metrics", () => {
    const done = { ...iteration, index: 2, metrics: { feedback: { effect, mark_effects: [{ mark_id: 9, steps: 3, before: 0, after: -1.2 }, { mark_id: "x" }] } } };
    const m = markEffects(done);
    expect([...m.keys()]).toEqual([9]);
    expect(m.get(9)).toEqual({ markId: 9, steps: 3, before: 0, after: -1.2 });
    const rows = iterationEffects([done, { ...iteration, index: 1, metrics: {} }]);
    expect(rows).toEqual([{ iteration: 2, markedSteps: 3, markedBefore: 0, markedAfter: -0.4, unmarkedBefore: 0, unmarkedAfter: -0.05, shapedBefore: -10, shapedAfter: -11.5 }]);
    expect(markEffects({ metrics: {} }).size).toBe(0);
  });

  it("sums the shaped return under each R_s; none after the refit until it exists", () => {
    const t = makeTrajectory(1, 0, 4); // R_env −1, 0, −1, 0
    t.steps.forEach((s) => (s.shaping_before = -0.25));
    expect(shapedReturn(t, "before")).toBeCloseTo(-3);
    expect(shapedReturn(t, "after")).toBeNull();
    t.steps.forEach((s) => (s.shaping = -0.5));
    expect(shapedReturn(t, "after")).toBeCloseTo(-4);
    expect(signed(-0.5)).toBe("−0.50");
    expect(signed(0.25, 1)).toBe("+0.3");
  });

  it("the dashboard chart says when no iteration was refitted yet", () => {
    const { unmount } = render(<FeedbackChart rows={[]} />);
    expect(screen.getByTestId("feedback-chart").dataset.iterations).toBe("0");
    expect(screen.getAllByText(/No values yet/)).toHaveLength(2);
    unmount();
    render(<FeedbackChart rows={iterationEffects([{ ...iteration, metrics: { feedback: { effect } } }])} />);
    expect(screen.getByTestId("feedback-chart").dataset.iterations).toBe("1");
    expect(screen.queryByText(/No values yet/)).toBeNull();
  });
});
