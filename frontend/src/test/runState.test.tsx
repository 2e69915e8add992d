import { render, screen, within } from "@testing-library/react";
import { afterEach, describe, expect, it, vi } from "vitest";
import { RunDashboard } from "../pages/RunDashboard";
import { canResume, readOnlyReason, shownIterationStatus } from "../lib/runState";
import { gridEnv, iteration, run } from "./fixtures";
import { json, sseStream, stubFetch } from "./http";

afterEach(() => vi.unstubAllGlobals());

describe("run state shown as it is", () => {
  it("an iteration of a stopped run is stopped, whatever phase it stopped in", () => {
    expect(shownIterationStatus("stopped", "training")).toBe("stopped");
    expect(shownIterationStatus("stopped", "awaiting_feedback")).toBe("stopped");
    expect(shownIterationStatus("stopped", "done")).toBe("done");
    expect(shownIterationStatus("running", "training")).toBe("training");
    expect(shownIterationStatus("failed", "shaping")).toBe("failed");
  });

  it("says why a review is read-only, and which runs can resume", () => {
    expect(readOnlyReason({ id: 1, status: "awaiting_feedback" }, { index: 2, status: "awaiting_feedback" })).toBeNull();
    expect(readOnlyReason({ id: 1, status: "stopped" }, { index: 2, status: "awaiting_feedback" })).toMatch(/run is stopped.*Resume/);
    expect(readOnlyReason({ id: 1, status: "done" }, { index: 2, status: "done" })).toMatch(/finished/);
    expect(readOnlyReason({ id: 1, status: "running" }, { index: 2, status: "shaping" })).toMatch(/submitted/);
    expect([canResume({ status: "stopped" }), canResume({ status: "failed" }), canResume({ status: "done" })]).toEqual([true, true, false]);
  });

  it("the dashboard of a stopped run shows its iteration as stopped, offers Resume and no review", async () => {
    stubFetch(
      (r) => (r.url.pathname === "/api/v1/runs/7" ? json({ ...run, status: "stopped" }) : undefined),
      (r) =>
        r.url.pathname === "/api/v1/runs/7/iterations"
          ? json({ items: [{ ...iteration, status: "training", progress: 0.34 }], total: 1, limit: 50, offset: 0 })
          : undefined,
      (r) => (r.url.pathname === "/api/v1/runs/7/events" ? sseStream().response : undefined),
    );
    render(<RunDashboard runId={7} envs={[gridEnv]} />);
    await screen.findByRole("heading", { name: "test run" });
    const node = await screen.findByTestId("iteration-timeline");
    await within(node).findByText("Stopped");
    expect(within(node).queryByText("Training")).toBeNull();
    expect(screen.getByText(/stopped at 34%/)).toBeInTheDocument();
    expect(screen.getByTestId("resume-run")).toBeInTheDocument();
    expect(screen.queryByTestId("review-link")).toBeNull();
  });
});
