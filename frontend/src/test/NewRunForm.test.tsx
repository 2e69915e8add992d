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
    expect(onCreate.mock.calls[1][0]).toMatchObject({ auto: true });
  });
});
