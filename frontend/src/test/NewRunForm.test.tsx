import { render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { describe, expect, it, vi } from "vitest";
import { ApiError } from "../api/errors";
import { NewRunForm } from "../components/NewRunForm";
import { gridEnv } from "./fixtures";

const inventory = {
  ...gridEnv,
  name: "inventory",
  title: "Inventory",
  features: [{ name: "stock", low: 0, high: 50, kind: "discrete" as const, description: "" }],
  defaults: { k: 10000, n: 30, m: 10, l: 7, p: 10000, lmbda: 0.5 },
  simulated_users: [
    { name: "default", description: "looks at the best-ranked trajectory" },
    { name: "summary", description: "looks at every summary trajectory" },
  ],
};

describe("NewRunForm", () => {
  it("fills each environment's defaults, validates before sending, keeps input on an API error", async () => {
    const user = userEvent.setup({ delay: null });
    const onCreate = vi.fn().mockRejectedValueOnce(new ApiError(422, "k: must be at least 10")).mockResolvedValueOnce({ id: 3 });
    const onCreated = vi.fn();
    render(<NewRunForm envs={[gridEnv, inventory]} onCreate={onCreate} onCreated={onCreated} />);
    const k = screen.getByRole("textbox", { name: /^k / }) as HTMLInputElement;
    expect(k.value).toBe("20000");
    expect((screen.getByRole("textbox", { name: /^λ/ }) as HTMLInputElement).value).toBe("0.1");
    await user.click(screen.getByLabelText(/Inventory/));
    expect(k.value).toBe("10000");
    expect((screen.getByRole("textbox", { name: /^l / }) as HTMLInputElement).value).toBe("7");

    await user.clear(k);
    await user.type(k, "12.5");
    await user.click(screen.getByRole("button", { name: "Start run" }));
    expect(screen.getByText("Enter a whole number.")).toBeInTheDocument();
    expect(onCreate).not.toHaveBeenCalled();

    await user.clear(k);
    await user.type(k, "5");
    await user.click(screen.getByRole("button", { name: "Start run" }));
    expect(await screen.findByRole("alert")).toHaveTextContent("k: must be at least 10");
    expect(k.value).toBe("5");
    expect(onCreate).toHaveBeenCalledWith(expect.objectContaining({ env: "inventory", k: 5, l: 7, lmbda: 0.5, auto: false }));

    await user.click(screen.getByLabelText(/Simulated user/));
    await user.click(screen.getByRole("button", { name: "Start run" }));
    await waitFor(() => expect(onCreated).toHaveBeenCalledWith({ id: 3 }));
    expect(onCreate.mock.calls[1][0]).toMatchObject({ auto: true, simulated_user: "default" });
  });

  it("offers the environment's other simulated users for an auto run", async () => {
    const user = userEvent.setup({ delay: null });
    const onCreate = vi.fn().mockResolvedValue({ id: 4 });
    render(<NewRunForm envs={[inventory, gridEnv]} onCreate={onCreate} onCreated={vi.fn()} />);
    expect(screen.queryByRole("combobox", { name: /Which simulated user/ })).toBeNull(); // only for auto runs
    await user.click(screen.getByLabelText(/Simulated user/));
    const pick = screen.getByRole("combobox", { name: /Which simulated user/ });
    expect(screen.getByText("looks at the best-ranked trajectory")).toBeInTheDocument();
    await user.selectOptions(pick, "summary");
    expect(screen.getByText("looks at every summary trajectory")).toBeInTheDocument();
    await user.click(screen.getByRole("button", { name: "Start run" }));
    await waitFor(() => expect(onCreate).toHaveBeenCalled());
    expect(onCreate.mock.calls[0][0]).toMatchObject({ env: "inventory", auto: true, simulated_user: "summary" });
    await user.click(screen.getByLabelText(/GridWorld/)); // one user only: no choice shown
    expect(screen.queryByRole("combobox", { name: /Which simulated user/ })).toBeNull();
  });

  it("with Me selected, the help says what a person does, not what the simulated user does", async () => {
    const user = userEvent.setup({ delay: null });
    render(<NewRunForm envs={[gridEnv]} onCreate={vi.fn()} onCreated={vi.fn()} />);
    expect(screen.getByTestId("feedback-help")).toHaveTextContent("You review each iteration in the browser");
    await user.click(screen.getByLabelText(/Simulated user/));
    expect(screen.queryByTestId("feedback-help")).toBeNull();
  });
});

describe("NewRunForm's Advanced section", () => {
  it("is generated from GET /envs: each parameter with its default and what it does; only changed ones are sent", async () => {
    const user = userEvent.setup({ delay: null });
    const onCreate = vi.fn().mockResolvedValue({ id: 5 });
    render(<NewRunForm envs={[gridEnv]} onCreate={onCreate} onCreated={vi.fn()} />);
    const advanced = screen.getByTestId("advanced-params");
    // every scalar parameter without its own control, none of k (above) or dqn (an object)
    const labels = Array.from(advanced.querySelectorAll(".field > span")).map((e) => e.textContent);
    expect(labels).toEqual([
      "b0_windows (default: full)",
      "eval_episodes (default: 100)",
      "noise_std (default: 0.001)",
      "relabel (default: on)",
    ]);
    expect(screen.getByText("B⁽⁰⁾ windows: every length or length l only")).toBeInTheDocument();
    expect(screen.getByText("recompute the stored shaped rewards when R_s changes")).toBeInTheDocument();

    await user.click(screen.getByText("Advanced"));
    const windows = screen.getByRole("combobox", { name: /^b0_windows/ });
    expect(Array.from((windows as HTMLSelectElement).options).map((o) => o.textContent)).toEqual(["default (full)", "all", "full"]);
    const evalEpisodes = screen.getByRole("textbox", { name: /^eval_episodes/ });
    await user.type(evalEpisodes, "0");
    await user.click(screen.getByRole("button", { name: "Start run" }));
    expect(screen.getByText("At least 1.")).toBeInTheDocument();
    expect(onCreate).not.toHaveBeenCalled();

    await user.clear(evalEpisodes);
    await user.type(evalEpisodes, "5");
    await user.selectOptions(windows, "all");
    await user.selectOptions(screen.getByRole("combobox", { name: /^relabel/ }), "false");
    await user.click(screen.getByRole("button", { name: "Start run" }));
    await waitFor(() => expect(onCreate).toHaveBeenCalled());
    const body = onCreate.mock.calls[0][0];
    expect(body).toMatchObject({ env: "gridworld", b0_windows: "all", eval_episodes: 5, relabel: false });
    expect(body).not.toHaveProperty("noise_std"); // left at the default: the server's
  });

  it("starts from the new environment's defaults when the environment changes", async () => {
    const user = userEvent.setup({ delay: null });
    const inv = { ...inventory, params: (gridEnv.params ?? []).map((p) => (p.name === "b0_windows" ? { ...p, default: "all" } : p)) };
    render(<NewRunForm envs={[gridEnv, inv]} onCreate={vi.fn()} onCreated={vi.fn()} />);
    await user.click(screen.getByText("Advanced"));
    await user.selectOptions(screen.getByRole("combobox", { name: /^b0_windows/ }), "all");
    await user.click(screen.getByLabelText(/Inventory/));
    const windows = screen.getByRole("combobox", { name: /^b0_windows \(default: all\)/ }) as HTMLSelectElement;
    expect(windows.value).toBe("");
  });
});
