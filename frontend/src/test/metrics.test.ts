import { describe, expect, it } from "vitest";
import type { Iteration } from "../api/types";
import { convergenceRows, references } from "../lib/metrics";
import { messageFromBody } from "../api/errors";

const it_ = (index: number, metrics: Record<string, unknown>, n_marks?: number): Iteration =>
  ({ index, status: "done", progress: 1, metrics, marks_count: n_marks }) as Iteration;

describe("convergence data", () => {
  it("reads returns, the task metric and marks per iteration, in order", () => {
    const rows = convergenceRows(
      [it_(2, { env_return: -20, true_return: -30, goal: 0.5 }, 1), it_(1, { env_return: -51, true_return: -51, goal: 0, baselines: { m_env: { env_return: -51, true_return: -51, goal: 0 }, m_true: { true_return: -5.5, goal: 1 } } }, 2)],
      "goal",
    );
    expect(rows).toEqual([
      { iteration: 1, env: -51, true: -51, metric: 0, marks: 2 },
      { iteration: 2, env: -20, true: -30, metric: 0.5, marks: 1 },
    ]);
  });

  it("finds M_env / M_true reference values stored with an iteration", () => {
    const refs = references([it_(1, { baselines: { m_env: { env_return: -51, true_return: -51 }, m_true: { true_return: -5.5, goal: 1 } } })], "goal");
    expect(refs).toEqual([
      { label: "M_env", env: -51, true: -51, metric: null },
      { label: "M_true", env: null, true: -5.5, metric: 1 },
    ]);
    expect(references([it_(1, {})], "goal")).toEqual([]);
  });
});

describe("API error messages", () => {
  it("uses the server's detail, else a sentence for the status", () => {
    expect(messageFromBody(422, { detail: "l must be between 1 and 100, got 0", code: "invalid" })).toBe("l must be between 1 and 100, got 0");
    expect(messageFromBody(422, { detail: [{ loc: ["body", "k"], msg: "Input should be greater than 0" }] })).toBe("k: Input should be greater than 0");
    expect(messageFromBody(500, null)).toMatch(/internal error. Your input is kept/);
    expect(messageFromBody(0, null)).toMatch(/could not be reached/);
  });
});
