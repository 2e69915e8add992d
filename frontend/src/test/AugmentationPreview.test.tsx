import { render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { afterEach, describe, expect, it, vi } from "vitest";
import type { NewMark } from "../api/types";
import { AugmentationPreview, RefitPenalties } from "../components/AugmentationPreview";
import { iteration, makeMark } from "./fixtures";
import { json, stubFetch } from "./http";

const mark: NewMark = { trajectory_id: 11, start_step: 2, end_step: 3, explanation: { kind: "feature", features: ["orient"] } };
const feats = (orient: number, x: number) => ({ agent_x: x, agent_y: 0, goal_x: 4, goal_y: 4, orient });
const preview = {
  p: 100,
  length: 2,
  kept: ["orient"],
  sample: [
    { length: 2, steps: [{ features: feats(1, 3), action: 1, action_name: "turn" }, { features: feats(2, 0), action: 0, action_name: "forward" }], final: feats(3, 2) },
    { length: 2, steps: [{ features: feats(1, 4), action: 0, action_name: "forward" }, { features: feats(2, 1), action: 0, action_name: "forward" }], final: feats(3, 0) },
  ],
  buffer: { buffer_size: 3000, matched: 123, matched_marked: 5, m_a: 3 },
  buffer_note: null,
  lmbda: 0.1,
};

afterEach(() => {
  vi.restoreAllMocks();
  vi.unstubAllGlobals();
});

describe("AugmentationPreview", () => {
  it("previews the drafted mark: the windows it adds, kept values marked, and what Algorithm 1 re-counts", async () => {
    stubFetch((r) => (r.method === "POST" && r.url.pathname === "/api/v1/runs/7/iterations/1/marks/preview" ? json(preview) : undefined));
    const sent = vi.mocked(globalThis.fetch);
    const { rerender } = render(<AugmentationPreview runId={7} iteration={1} mark={mark} />);
    await userEvent.click(screen.getByTestId("preview-augmentation"));
    const result = await screen.findByTestId("preview-result");
    expect(await (sent.mock.calls[0][0] as Request).clone().json()).toEqual(mark);
    expect(result.textContent).toContain("Adds 100 windows of 2 steps, each keeping the marked values of orient");
    expect(screen.getByTestId("preview-recount").textContent).toContain("re-counts 123 of the 3,000 stored windows (M + 1; 5 of them from earlier marks); the new windows get M = 3");
    const tables = screen.getAllByTestId("preview-window");
    expect(tables).toHaveLength(2);
    const kept = [...tables[0].querySelectorAll("td.kept")].map((td) => td.textContent);
    expect(kept).toEqual(["1", "2", "3"]); // orient at both steps and the final state
    expect(tables[0].textContent).toContain("turn");
    // another draft: the preview is of the old one, so it goes
    rerender(<AugmentationPreview runId={7} iteration={1} mark={{ ...mark, end_step: 4 }} />);
    expect(screen.queryByTestId("preview-result")).toBeNull();
  });

  it("waits for a complete mark and shows why the API refuses one", async () => {
    stubFetch(() => json({ detail: "the range 0..7 spans 8 steps; this run allows at most l=5." }, 422));
    const { rerender } = render(<AugmentationPreview runId={7} iteration={1} mark={null} />);
    expect(screen.getByTestId("preview-augmentation")).toHaveProperty("disabled", true);
    rerender(<AugmentationPreview runId={7} iteration={1} mark={{ ...mark, start_step: 0, end_step: 7 }} />);
    await userEvent.click(screen.getByTestId("preview-augmentation"));
    await waitFor(() => expect(screen.getByRole("alert").textContent).toContain("at most l=5"));
  });
});

describe("RefitPenalties", () => {
  it("shows, per applied mark, what R_s gives its augmented windows after the refit", () => {
    const marks = [
      { ...makeMark(5, mark), status: "applied" as const },
      { ...makeMark(3, { ...mark, start_step: 0, end_step: 1 }), status: "applied" as const },
    ];
    const it = { ...iteration, status: "done" as const, metrics: { feedback: { rs_augmented_per_mark: [-1.5, -0.5], matched_per_mark: [40, 0], mark_counts: [3, 1] } } };
    render(<RefitPenalties iteration={it} marks={marks} lmbda={0.1} />);
    const rows = [...screen.getByTestId("refit-penalties").querySelectorAll("tbody tr")].map((tr) =>
      [...tr.querySelectorAll("td")].map((td) => td.textContent),
    );
    // the worker's per-mark lists follow the marks' ids: mark 3 (steps 0–1) first
    expect(rows).toEqual([
      ["0–1 (#1)", "40", "3", "-1.50", "-0.15"],
      ["2–3 (#1)", "0", "1", "-0.50", "-0.05"],
    ]);
  });

  it("shows nothing before a refit", () => {
    const { container } = render(<RefitPenalties iteration={iteration} marks={[]} lmbda={0.1} />);
    expect(container.innerHTML).toBe("");
  });
});
