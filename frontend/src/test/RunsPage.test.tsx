import { render, screen, waitFor, within } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { beforeEach, describe, expect, it, vi } from "vitest";
import { ApiError } from "../api/errors";
import type { Run } from "../api/types";
import { gridEnv, run } from "./fixtures";

const state = vi.hoisted(() => ({ runs: [] as Run[], deleteError: null as Error | null }));

vi.mock("../api/client", () => ({
  api: {
    listRuns: vi.fn(async () => [...state.runs]),
    deleteRun: vi.fn(async (id: number) => {
      if (state.deleteError) throw state.deleteError;
      state.runs = state.runs.filter((r) => r.id !== id);
    }),
    createRun: vi.fn(),
  },
}));

import { api } from "../api/client";
import { RunsPage } from "../pages/RunsPage";

const rowOf = (id: number) => screen.getByRole("link", { name: `Run ${id}` }).closest("tr") as HTMLElement;

describe("RunsPage delete", () => {
  beforeEach(() => {
    vi.mocked(api.deleteRun).mockClear();
    state.deleteError = null;
    state.runs = [
      { ...run, id: 1, name: "", status: "done" },
      { ...run, id: 2, name: "", status: "running" },
      { ...run, id: 3, name: "", status: "stopped" },
    ];
  });

  it("offers Delete only for finished runs, asks first, then removes the row", async () => {
    const user = userEvent.setup({ delay: null });
    render(<RunsPage envs={[gridEnv]} showForm={false} />);
    await screen.findByRole("link", { name: "Run 1" });
    expect(within(rowOf(2)).queryByRole("button", { name: /Delete/ })).toBeNull(); // running: stop it first
    expect(within(rowOf(3)).getByRole("button", { name: "Delete run 3" })).toBeInTheDocument();

    // cancel: nothing is deleted
    await user.click(within(rowOf(1)).getByRole("button", { name: "Delete run 1" }));
    await user.click(within(rowOf(1)).getByRole("button", { name: "Cancel" }));
    expect(api.deleteRun).not.toHaveBeenCalled();
    expect(window.location.hash).not.toContain("/runs/1");

    await user.click(within(rowOf(1)).getByRole("button", { name: "Delete run 1" }));
    const confirm = within(rowOf(1)).getByRole("group", { name: "Confirm deleting run 1" });
    await user.click(within(confirm).getByRole("button", { name: "Delete" }));
    await waitFor(() => expect(screen.queryByRole("link", { name: "Run 1" })).toBeNull());
    expect(api.deleteRun).toHaveBeenCalledWith(1);
    expect(screen.getByRole("link", { name: "Run 3" })).toBeInTheDocument();
    expect(screen.queryByRole("alert")).toBeNull();
  });

  it("shows the API's reason on a 409 and keeps the row", async () => {
    const user = userEvent.setup({ delay: null });
    const detail = "run 3 is stopped, but a worker is still finishing a chunk of iteration 1; retry in a few seconds";
    state.deleteError = new ApiError(409, detail);
    render(<RunsPage envs={[gridEnv]} showForm={false} />);
    await user.click(await screen.findByRole("button", { name: "Delete run 3" }));
    await user.click(within(rowOf(3)).getByRole("button", { name: "Delete" }));
    expect(await screen.findByRole("alert")).toHaveTextContent(detail);
    expect(screen.getByRole("link", { name: "Run 3" })).toBeInTheDocument();

    // retry once the worker let go
    state.deleteError = null;
    await user.click(within(rowOf(3)).getByRole("button", { name: "Delete" }));
    await waitFor(() => expect(screen.queryByRole("link", { name: "Run 3" })).toBeNull());
    expect(screen.queryByRole("alert")).toBeNull();
  });

  it("treats a 404 (deleted elsewhere) as gone", async () => {
    const user = userEvent.setup({ delay: null });
    state.deleteError = new ApiError(404, "run 1 not found");
    render(<RunsPage envs={[gridEnv]} showForm={false} />);
    await user.click(await screen.findByRole("button", { name: "Delete run 1" }));
    state.runs = state.runs.filter((r) => r.id !== 1);
    await user.click(within(rowOf(1)).getByRole("button", { name: "Delete" }));
    await waitFor(() => expect(screen.queryByRole("link", { name: "Run 1" })).toBeNull());
    expect(screen.queryByRole("alert")).toBeNull();
  });
});

describe("RunsPage branches", () => {
  it("says which runs are branches of which", async () => {
    state.runs = [
      { ...run, id: 1, name: "" },
      { ...run, id: 2, name: "", parent_run_id: 1, forked_from_iteration: 3, branch_kind: "fork" },
      { ...run, id: 3, name: "", parent_run_id: 1, forked_from_iteration: 2, branch_kind: "revert" },
    ];
    render(<RunsPage envs={[gridEnv]} showForm={false} />);
    await screen.findByRole("link", { name: "Run 1" });
    expect(within(rowOf(1)).queryByTestId("branch-of")).toBeNull();
    expect(within(rowOf(2)).getByTestId("branch-of").textContent).toBe(" fork of run 1 at 3");
    expect(within(rowOf(3)).getByTestId("branch-of").textContent).toBe(" kept by the revert of run 1 to 2");
  });
});
