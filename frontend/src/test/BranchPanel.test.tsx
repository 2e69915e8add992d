import { render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { afterEach, describe, expect, it, vi } from "vitest";
import type { BranchFamily, Iteration, Run } from "../api/types";
import { BranchPanel, familyRows } from "../components/BranchPanel";
import { gridEnv, iteration, run } from "./fixtures";
import { json, stubFetch, type SeenRequest } from "./http";

const done = (index: number, env: number): Iteration => ({ ...iteration, index, status: "done", metrics: { env_return: env, true_return: env }, n_marks: 1, marks_count: 1 });
const its = [done(1, -20), done(2, -12), { ...iteration, index: 3, metrics: { true_return: -9 } }];
const fork: Run = { ...run, id: 8, name: "test run · fork at 2", parent_run_id: 7, forked_from_iteration: 2, branch_kind: "fork" };
const family: BranchFamily = {
  root_id: 7,
  runs: [
    { run, iterations: its },
    { run: fork, iterations: [done(1, -20), done(2, -12), { ...iteration, index: 3, metrics: { true_return: -5 } }] },
  ],
};

afterEach(() => {
  vi.restoreAllMocks();
  vi.unstubAllGlobals();
  window.location.hash = "";
});

function stub(extra: (r: SeenRequest) => Response | undefined = () => undefined) {
  return stubFetch(extra, (r) => (r.url.pathname === "/api/v1/runs/7/branches" ? json(family) : undefined));
}

describe("BranchPanel", () => {
  it("forks an iteration and opens the fork's review of it", async () => {
    stub((r) => {
      if (r.method === "POST" && r.url.pathname === "/api/v1/runs/7/fork") return json(fork, 201);
      return undefined;
    });
    const fetchSpy = vi.mocked(globalThis.fetch);
    render(<BranchPanel run={run} iterations={its} env={gridEnv} onReverted={() => undefined} />);
    await userEvent.click(screen.getByTestId("fork-2"));
    await waitFor(() => expect(window.location.hash).toBe("#/runs/8/iterations/2"));
    const call = fetchSpy.mock.calls.find(([req]) => req instanceof Request && req.url.endsWith("/runs/7/fork"));
    expect(await (call![0] as Request).clone().json()).toEqual({ iteration: 2 });
  });

  it("draws every branch of the family on one chart and links the others", async () => {
    stub();
    render(<BranchPanel run={run} iterations={its} env={gridEnv} onReverted={() => undefined} />);
    const list = await screen.findByTestId("branch-list");
    expect(list.textContent).toContain("test run");
    expect(screen.getByRole("link", { name: "test run · fork at 2" }).getAttribute("href")).toBe("#/runs/8");
    expect(screen.getByTestId("branch-chart")).toBeTruthy();
    expect(familyRows(family, true)).toEqual([
      { iteration: 1, run_7: -20, run_8: -20 },
      { iteration: 2, run_7: -12, run_8: -12 },
      { iteration: 3, run_7: -9, run_8: -5 },
    ]);
  });

  it("reverts after asking, and says why not when the API refuses", async () => {
    vi.spyOn(window, "confirm").mockReturnValue(true);
    let answer = json({ run, kept: { ...run, id: 9, branch_kind: "revert", parent_run_id: 7 } });
    stub((r) => (r.method === "POST" && r.url.pathname === "/api/v1/runs/7/revert" ? answer : undefined));
    const onReverted = vi.fn();
    render(<BranchPanel run={run} iterations={its} env={gridEnv} onReverted={onReverted} />);
    // the iteration the run awaits feedback on now cannot be reverted to: it is where the run is
    expect(screen.queryByTestId("revert-3")).toBeNull();
    await userEvent.click(screen.getByTestId("revert-1"));
    await waitFor(() => expect(onReverted).toHaveBeenCalledTimes(1));
    answer = json({ detail: "run 7 is running; stop it first (POST /runs/7/stop), then revert it" }, 409);
    await userEvent.click(screen.getByTestId("revert-2"));
    expect((await screen.findByRole("alert")).textContent).toContain("stop it first");
    expect(onReverted).toHaveBeenCalledTimes(1);
  });

  it("says where a branch comes from", async () => {
    stubFetch((r) => (r.url.pathname === "/api/v1/runs/8/branches" ? json(family) : undefined));
    render(<BranchPanel run={fork} iterations={its} env={gridEnv} onReverted={() => undefined} />);
    expect(screen.getByTestId("branch-origin").textContent).toBe("Forked from run 7 at iteration 2");
  });
});
