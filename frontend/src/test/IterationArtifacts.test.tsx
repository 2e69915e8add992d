import { render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { afterEach, beforeEach, describe, expect, it, vi } from "vitest";
import { setToken } from "../api/client";
import { IterationArtifacts, fmtBytes } from "../components/IterationArtifacts";
import { recordDownloads } from "./downloads";
import { json, stubFetch, type SeenRequest } from "./http";

const LIST = "/api/v1/runs/7/iterations/2/artifacts";
const items = [
  { name: "model.zip", size: 2_500_000, media_type: "application/zip", description: "the DQN agent", source_iteration: 2 },
  { name: "reward_model.pt", size: 900, media_type: "application/octet-stream", description: "R_s", source_iteration: 1 },
];

let saved: { href: string; download: string }[] = [];

beforeEach(() => {
  saved = recordDownloads("blob:http://localhost/a");
});

afterEach(() => {
  setToken(null);
  vi.restoreAllMocks();
  vi.unstubAllGlobals();
});

describe("iteration files", () => {
  it("lists the files when opened and downloads one with the token under the server's name", async () => {
    setToken("tok-1");
    const isFile = (r: SeenRequest) => r.url.pathname === `${LIST}/model.zip`;
    const { requests } = stubFetch(
      (r) => (r.url.pathname === LIST ? json({ items }) : undefined),
      (r) =>
        isFile(r)
          ? new Response(new Blob(["zip"]), {
              headers: { "Content-Type": "application/zip", "Content-Disposition": 'attachment; filename="run-7-iteration-2-model.zip"' },
            })
          : undefined,
    );
    render(<IterationArtifacts runId={7} index={2} />);
    expect(requests).toHaveLength(0); // nothing fetched before the person opens it
    await userEvent.click(screen.getByText("Files"));
    expect(await screen.findByRole("button", { name: "model.zip" })).toBeInTheDocument();
    expect(screen.getByText("2.4 MB")).toBeInTheDocument();
    expect(screen.getByText(/from iteration 1/)).toBeInTheDocument(); // R_s carried over from iteration 1
    await userEvent.click(screen.getByRole("button", { name: "model.zip" }));
    await waitFor(() => expect(saved).toEqual([{ href: "blob:http://localhost/a", download: "run-7-iteration-2-model.zip" }]));
    expect(requests.find(isFile)!.headers.get("Authorization")).toBe("Bearer tok-1");
  });

  it("shows a failed download's reason and saves nothing", async () => {
    stubFetch(
      (r) => (r.url.pathname === LIST ? json({ items: [items[0]] }) : undefined),
      (r) => (r.url.pathname === `${LIST}/model.zip` ? json({ detail: "artifact 'model.zip' of iteration 2 of run 7 not found", code: "not_found" }, 404) : undefined),
    );
    render(<IterationArtifacts runId={7} index={2} />);
    await userEvent.click(screen.getByText("Files"));
    await userEvent.click(await screen.findByRole("button", { name: "model.zip" }));
    expect(await screen.findByText(/The download failed/)).toBeInTheDocument();
    expect(saved).toHaveLength(0);
  });

  it("formats sizes", () => {
    expect([fmtBytes(12), fmtBytes(2048), fmtBytes(3 * 1024 * 1024)]).toEqual(["12 B", "2.0 KB", "3.0 MB"]);
  });
});
