import { render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { afterEach, beforeEach, describe, expect, it, vi } from "vitest";
import { setToken } from "../api/client";
import { RunDashboard } from "../pages/RunDashboard";
import { gridEnv, iteration, run } from "./fixtures";
import { recordDownloads } from "./downloads";
import { json, sseStream, stubFetch, type SeenRequest } from "./http";

let saved: { href: string; download: string }[] = [];

beforeEach(() => {
  saved = recordDownloads();
});

afterEach(() => {
  setToken(null);
  vi.restoreAllMocks();
  vi.unstubAllGlobals();
});

const file = (name: string, type: string) =>
  new Response(new Blob(["x"]), { headers: { "Content-Type": type, "Content-Disposition": `attachment; filename="${name}"` } });

describe("run downloads", () => {
  it.each([
    ["Feedback dataset", "/api/v1/runs/7/export/dataset", "run-7-feedback.parquet", "application/vnd.apache.parquet"],
    ["TensorBoard logs", "/api/v1/runs/7/tensorboard", "run-7-tensorboard.tar.gz", "application/gzip"],
  ])("%s is fetched with the token and saved under the server's name", async (label, path, name, type) => {
    setToken("tok-9");
    const { requests } = stubFetch(
      (r) => (r.url.pathname === path ? file(name, type) : undefined),
      (r) => (r.url.pathname === "/api/v1/runs/7" ? json(run) : undefined),
      (r) => (r.url.pathname === "/api/v1/runs/7/iterations" ? json({ items: [iteration], total: 1, limit: 50, offset: 0 }) : undefined),
      (r) => (r.url.pathname === "/api/v1/runs/7/events" ? sseStream().response : undefined),
    );
    render(<RunDashboard runId={7} envs={[gridEnv]} />);
    await userEvent.click(await screen.findByRole("button", { name: label }));
    await waitFor(() => expect(saved.map((f) => f.download)).toEqual([name]));
    const req = requests.find((r: SeenRequest) => r.url.pathname === path)!;
    expect(req.headers.get("Authorization")).toBe("Bearer tok-9");
  });
});
