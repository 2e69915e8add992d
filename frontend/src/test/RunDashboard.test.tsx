import { render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { afterEach, beforeEach, describe, expect, it, vi } from "vitest";
import { api, filenameFromDisposition, setToken } from "../api/client";
import { RunDashboard } from "../pages/RunDashboard";
import { gridEnv, iteration, run } from "./fixtures";
import { json, sseStream, stubFetch, type SeenRequest } from "./http";

const isExport = (r: SeenRequest) => r.url.pathname === "/api/v1/runs/7/export";

/** The dashboard's own calls (run, iterations, event stream) answered; `exportRoute` answers the export. */
function stubApi(exportRoute: (r: SeenRequest) => Response, events: () => Response = () => sseStream().response) {
  return stubFetch(
    (r) => (isExport(r) ? exportRoute(r) : undefined),
    (r) => (r.url.pathname === "/api/v1/runs/7" ? json(run) : undefined),
    (r) => (r.url.pathname === "/api/v1/runs/7/iterations" ? json({ items: [iteration], total: 1, limit: 50, offset: 0 }) : undefined),
    (r) => (r.url.pathname === "/api/v1/runs/7/events" ? events() : undefined),
  );
}

let saved: { href: string; download: string }[] = [];
const createObjectURL = vi.fn((_b: Blob) => "blob:http://localhost/export-1");
const revokeObjectURL = vi.fn();

beforeEach(() => {
  setToken(null);
  saved = [];
  createObjectURL.mockClear();
  revokeObjectURL.mockClear();
  // jsdom has no object URLs, and clicking a link would try to navigate: record the download instead
  Object.assign(URL, { createObjectURL, revokeObjectURL });
  vi.spyOn(HTMLAnchorElement.prototype, "click").mockImplementation(function (this: HTMLAnchorElement) {
    saved.push({ href: this.href, download: this.download });
  });
});

afterEach(() => {
  setToken(null);
  vi.restoreAllMocks();
  vi.unstubAllGlobals();
});

async function renderDashboard() {
  render(<RunDashboard runId={7} envs={[gridEnv]} />);
  await screen.findByRole("heading", { name: "test run" });
}

describe("run export", () => {
  it("fetches the JSON export with the bearer token and saves it under the server's file name", async () => {
    setToken("tok-abc");
    const body = JSON.stringify({ run: { id: 7 }, iterations: [], marks: [] });
    const { requests } = stubApi(() =>
      new Response(body, { headers: { "Content-Type": "application/json", "Content-Disposition": 'attachment; filename="run-7.json"' } }),
    );
    await renderDashboard();
    await userEvent.click(screen.getByRole("button", { name: "Export JSON" }));

    await waitFor(() => expect(saved).toHaveLength(1));
    const req = requests.find(isExport)!;
    expect(req.headers.get("Authorization")).toBe("Bearer tok-abc");
    expect(req.url.searchParams.get("format")).toBe("json");
    expect(saved[0]).toEqual({ href: "blob:http://localhost/export-1", download: "run-7.json" });
    const blob = createObjectURL.mock.calls[0][0];
    expect(await blob.text()).toBe(body);
    expect(document.querySelector("a[download]")).toBeNull(); // the temporary link is gone
    expect(screen.queryByRole("alert")).toBeNull();
  });

  it("asks for the right CSV table and uses its Content-Disposition name", async () => {
    setToken("tok-abc");
    const { requests } = stubApi((r) =>
      new Response("run,iteration\n7,1\n", {
        headers: { "Content-Type": "text/csv", "Content-Disposition": `attachment; filename="run-7-${r.url.searchParams.get("table")}.csv"` },
      }),
    );
    await renderDashboard();
    await userEvent.click(screen.getByRole("button", { name: "Metrics CSV" }));
    await waitFor(() => expect(saved).toHaveLength(1));
    const req = requests.find(isExport)!;
    expect(req.url.searchParams.get("format")).toBe("csv");
    expect(req.url.searchParams.get("table")).toBe("iterations");
    expect(req.headers.get("Authorization")).toBe("Bearer tok-abc");
    expect(saved[0].download).toBe("run-7-iterations.csv");
  });

  it("works without a token (local mode) and falls back to run-<id>.json without Content-Disposition", async () => {
    const { requests } = stubApi(() => new Response("{}", { headers: { "Content-Type": "application/json" } }));
    await renderDashboard();
    await userEvent.click(screen.getByRole("button", { name: "Export JSON" }));
    await waitFor(() => expect(saved).toHaveLength(1));
    expect(requests.find(isExport)!.headers.has("Authorization")).toBe(false);
    expect(saved[0].download).toBe("run-7.json");
  });

  it("shows the API's error message and saves nothing when the export is refused", async () => {
    setToken("expired");
    stubApi(() => json({ detail: "invalid or expired token", code: "unauthorized" }, 401, { "WWW-Authenticate": "Bearer" }));
    await renderDashboard();
    await userEvent.click(screen.getByRole("button", { name: "Marks CSV" }));
    expect(await screen.findByRole("alert")).toHaveTextContent("The export failed: invalid or expired token");
    expect(saved).toHaveLength(0);
    expect(createObjectURL).not.toHaveBeenCalled();
    expect(screen.getByRole("button", { name: "Marks CSV" })).toBeEnabled(); // can be tried again
  });

  it("says so when the server cannot be reached", async () => {
    stubFetch(() => Promise.reject(new TypeError("Failed to fetch")));
    await expect(api.exportRun(7, "json")).rejects.toThrow(/could not be reached/);
  });
});

describe("dashboard live updates", () => {
  it("opens the event stream with the token and says why live updates are off when it is refused", async () => {
    setToken("tok-abc");
    const { requests } = stubApi(
      () => json({}),
      () => json({ detail: "invalid or expired token" }, 403),
    );
    await renderDashboard();
    const events = await waitFor(() => requests.find((r) => r.url.pathname.endsWith("/events"))!);
    expect(events.headers.get("Authorization")).toBe("Bearer tok-abc");
    expect(await screen.findByText(/Live updates are off \(HTTP 403/)).toBeInTheDocument();
    expect(screen.getByTestId("live-dot")).not.toHaveClass("on");
  });
});

describe("filenameFromDisposition", () => {
  it.each([
    ['attachment; filename="run-7.json"', "run-7.json"],
    ["attachment; filename=run-7-marks.csv", "run-7-marks.csv"],
    [`attachment; filename="fallback.csv"; filename*=UTF-8''run%20%C3%A9.csv`, "run é.csv"],
    ['attachment; filename="../../etc/passwd"', "passwd"],
    ['attachment; filename="a\\"b.json"', 'a"b.json'],
    ["attachment", null],
    [null, null],
  ])("%s → %s", (header, name) => {
    expect(filenameFromDisposition(header)).toBe(name);
  });
});

describe("resume", () => {
  it("offers to resume a failed run and shows it running again", async () => {
    const failed = { ...run, status: "failed", error: "iteration 1: train attempt 3 of 3 failed: OSError: disk full" };
    let resumed = false;
    const { requests } = stubFetch(
      (r) => (r.url.pathname === "/api/v1/runs/7/resume" && r.method === "POST" ? ((resumed = true), json({ ...run, status: "running", error: null })) : undefined),
      (r) => (r.url.pathname === "/api/v1/runs/7" ? json(resumed ? { ...run, status: "running", error: null } : failed) : undefined),
      (r) => (r.url.pathname === "/api/v1/runs/7/iterations" ? json({ items: [iteration], total: 1, limit: 50, offset: 0 }) : undefined),
      (r) => (r.url.pathname === "/api/v1/runs/7/events" ? sseStream().response : undefined),
    );
    await renderDashboard();
    expect(screen.getByText(/disk full/)).toBeInTheDocument();
    await userEvent.click(screen.getByTestId("resume-run"));
    await waitFor(() => expect(requests.some((r) => r.url.pathname === "/api/v1/runs/7/resume")).toBe(true));
    await waitFor(() => expect(screen.queryByTestId("resume-run")).not.toBeInTheDocument());
    expect(screen.queryByText(/disk full/)).not.toBeInTheDocument();
  });
});

describe("run parameters", () => {
  it("lists every parameter the run trains with, marking those that differ from the environment's default", async () => {
    const custom = { ...run, params: { ...run.params, b0_windows: "all" as const, eval_episodes: 5 } };
    stubFetch(
      (r) => (r.url.pathname === "/api/v1/runs/7" ? json(custom) : undefined),
      (r) => (r.url.pathname === "/api/v1/runs/7/iterations" ? json({ items: [iteration], total: 1, limit: 50, offset: 0 }) : undefined),
      (r) => (r.url.pathname === "/api/v1/runs/7/events" ? sseStream().response : undefined),
    );
    await renderDashboard();
    const list = screen.getByTestId("run-params");
    const names = Array.from(list.querySelectorAll("dt")).map((e) => e.textContent);
    expect(names).toContain("rs_fit");
    expect(names).toContain("summary_episodes");
    expect(names).not.toContain("env");
    const row = (name: string) => Array.from(list.querySelectorAll(".param")).find((e) => e.querySelector("dt")?.textContent === name)!;
    expect(row("b0_windows").textContent).toBe("b0_windowsall (default full)");
    expect(row("b0_windows").className).toContain("changed");
    expect(row("eval_episodes").getAttribute("title")).toBe("fixed-seed episodes of each iteration's evaluation");
    expect(row("relabel").textContent).toBe("relabelon");
    expect(row("relabel").className).not.toContain("changed");
  });
});
