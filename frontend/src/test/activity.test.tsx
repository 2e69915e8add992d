import { render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { describe, expect, it, vi } from "vitest";
import type { Activity, EnvSpeed } from "../api/types";
import { ActivityNote, activityText } from "../components/ActivityNote";
import { NewRunForm } from "../components/NewRunForm";
import { estimateRun, fmtDuration } from "../lib/estimate";
import { gridEnv } from "./fixtures";

const act = (a: Partial<Activity>): Activity => ({ phase: "training", label: "training", iteration: 1, done: null, total: null, unit: "", since: null, eta_s: null, queue_position: null, busy: 0, ...a });

describe("what a wait is", () => {
  it("says the phase, how far it is and the time left, or the place in the queue", () => {
    expect(activityText(act({ phase: "b0", label: "building B⁽⁰⁾", done: 12, total: 50, unit: "episodes", eta_s: 40 }))).toBe("Building B⁽⁰⁾: 12 / 50 episodes · ≈ 40 s left");
    expect(activityText(act({ done: 15_000, total: 20_000, unit: "steps" }))).toBe("Training: 15k / 20k steps");
    expect(activityText(act({ phase: "fitting", label: "fitting R_s", done: 3, total: 20, unit: "epochs" }))).toBe("Fitting R_s: 3 / 20 epochs");
    expect(activityText(act({ phase: "waiting", label: "waiting for a worker", queue_position: 2, busy: 1 }))).toBe("Queued: waiting for a worker, 2nd in line (the workers are busy with 1 phase of other runs).");
    expect(activityText(act({ phase: "waiting", label: "waiting for a worker", queue_position: 1 }))).toBe("Queued: waiting for a worker, next in line.");
    expect(activityText(act({ phase: "init", label: "starting the run" }))).toBe("Starting the run…");
  });

  it("draws the phase's own figure as the bar, none while waiting or awaiting feedback", () => {
    const { rerender } = render(<ActivityNote activity={act({ phase: "evaluating", label: "evaluating", done: 5, total: 20, unit: "episodes" })} />);
    expect(screen.getByRole("progressbar")).toHaveAttribute("aria-valuenow", "25");
    rerender(<ActivityNote activity={act({ phase: "waiting", label: "waiting for a worker", queue_position: 1 })} />);
    expect(screen.queryByRole("progressbar")).toBeNull();
    rerender(<ActivityNote activity={act({ phase: "awaiting_feedback", label: "waiting for your feedback" })} />);
    expect(screen.queryByTestId("activity")).toBeNull();
  });

  it("estimates a run from the measured speed", () => {
    const speed: EnvSpeed = { env: "gridworld", chunks: 4, steps_per_s: 100, iteration_overhead_s: 5, feedback_s: 2, start_s: 10 };
    expect(estimateRun(speed, 1000, 3)).toBe(10 + 3 * (10 + 5 + 2));
    expect(estimateRun(speed, 1000, 3, true)).toBe(61 + 60);
    expect(estimateRun({ ...speed, steps_per_s: null }, 1000, 3)).toBeNull();
    expect(fmtDuration(61)).toBe("61 s");
    expect(fmtDuration(20 * 60)).toBe("20 min");
    expect(fmtDuration(5 * 3600)).toBe("5.0 h");
  });

  it("the new-run form shows the estimate for k × n and follows the fields", async () => {
    const user = userEvent.setup({ delay: null });
    const speedOf = vi.fn(async (): Promise<EnvSpeed> => ({ env: "gridworld", chunks: 3, steps_per_s: 200, iteration_overhead_s: 0, feedback_s: 0, start_s: 0 }));
    render(<NewRunForm envs={[gridEnv]} onCreate={vi.fn()} onCreated={vi.fn()} speedOf={speedOf} />);
    const est = await screen.findByTestId("run-estimate");
    expect(speedOf).toHaveBeenCalledWith("gridworld");
    const k = Number((document.querySelector('input[name="k"]') as HTMLInputElement).value);
    const n = Number((document.querySelector('input[name="n"]') as HTMLInputElement).value);
    expect(est).toHaveTextContent(`≈ ${fmtDuration((k * n) / 200)} for k × n = ${k} × ${n} training steps`);
    await user.clear(document.querySelector('input[name="n"]') as HTMLInputElement);
    await user.type(document.querySelector('input[name="n"]') as HTMLInputElement, "1");
    await waitFor(() => expect(screen.getByTestId("run-estimate")).toHaveTextContent(`≈ ${fmtDuration(k / 200)} for k × n = ${k} × 1 training steps`));
  });
});
