import { act, renderHook, waitFor } from "@testing-library/react";
import { afterEach, beforeEach, describe, expect, it, vi } from "vitest";
import { setToken } from "../api/client";
import { useRunEvents } from "../lib/useRunEvents";
import { json, sseStream, stubFetch, type SeenRequest } from "./http";

const isEvents = (r: SeenRequest) => r.url.pathname === "/api/v1/runs/7/events";

afterEach(() => {
  setToken(null);
  vi.useRealTimers();
  vi.unstubAllGlobals();
});

describe("useRunEvents (fetch-based event stream)", () => {
  beforeEach(() => setToken(null));

  it("sends the bearer token in token mode and delivers the parsed run / iteration events", async () => {
    setToken("tok-123");
    const stream = sseStream();
    const { requests } = stubFetch((r) => (isEvents(r) ? stream.response : undefined));
    const onChange = vi.fn();
    const { result, unmount } = renderHook(() => useRunEvents(7, onChange));

    await waitFor(() => expect(requests).toHaveLength(1));
    const req = requests[0];
    expect(req.headers.get("Authorization")).toBe("Bearer tok-123");
    expect(req.headers.get("Accept")).toBe("text/event-stream");
    await waitFor(() => expect(result.current.connected).toBe(true));

    act(() => {
      stream.raw(": ping - keep-alive comment\r\n\r\n");
      stream.send("iteration", { run_id: 7, index: 2, status: "training", progress: 0.25, steps_done: 50 });
      stream.send("run", { id: 7, status: "running", current_iteration: 2, error: null });
    });
    await waitFor(() => expect(result.current.status).toBe("running"));
    expect(result.current.currentIteration).toBe(2);
    expect(result.current.iterations[2]).toEqual({ index: 2, status: "training", progress: 0.25, steps_done: 50 });
    expect(result.current.error ?? null).toBeNull();
    await waitFor(() => expect(onChange).toHaveBeenCalled()); // status change → the page refetches (throttled)

    // progress within the same status only updates the live state
    act(() => stream.send("iteration", { run_id: 7, index: 2, status: "training", progress: 0.5, steps_done: 100 }));
    await waitFor(() => expect(result.current.iterations[2].progress).toBe(0.5));

    unmount(); // stops the stream
    expect(req.signal?.aborted).toBe(true);
  });

  it("sends no Authorization header in local (no-token) mode", async () => {
    const stream = sseStream();
    const { requests } = stubFetch((r) => (isEvents(r) ? stream.response : undefined));
    const { result, unmount } = renderHook(() => useRunEvents(7, () => {}));
    await waitFor(() => expect(result.current.connected).toBe(true));
    expect(requests[0].headers.has("Authorization")).toBe(false);
    act(() => stream.send("run", { id: 7, status: "running", current_iteration: 1, error: null }));
    await waitFor(() => expect(result.current.status).toBe("running"));
    unmount();
  });

  it("closes the stream once the run has ended", async () => {
    const stream = sseStream();
    const { requests } = stubFetch((r) => (isEvents(r) ? stream.response : undefined));
    const onChange = vi.fn();
    const { result } = renderHook(() => useRunEvents(7, onChange));
    await waitFor(() => expect(result.current.connected).toBe(true));
    act(() => stream.send("run", { id: 7, status: "done", current_iteration: 3, error: null }));
    await waitFor(() => expect(result.current.status).toBe("done"));
    expect(requests[0].signal?.aborted).toBe(true);
    await waitFor(() => expect(onChange).toHaveBeenCalledTimes(1));
  });

  it("reconnects (with the token) after the stream drops, and polls while it is down", async () => {
    vi.useFakeTimers();
    setToken("tok-9");
    const streams = [sseStream(), sseStream()];
    let n = 0;
    const { requests } = stubFetch((r) => (isEvents(r) ? streams[n++].response : undefined));
    const onChange = vi.fn();
    const { result, unmount } = renderHook(() => useRunEvents(7, onChange));
    await act(() => vi.advanceTimersByTimeAsync(10));
    expect(result.current.connected).toBe(true);

    await act(async () => {
      streams[0].end(); // e.g. the server's stream timeout
      await vi.advanceTimersByTimeAsync(10);
    });
    expect(result.current.connected).toBe(false);
    expect(result.current.error ?? null).toBeNull(); // a drop, not a refusal

    await act(() => vi.advanceTimersByTimeAsync(3100)); // EventSource's default retry delay; one poll on the way
    expect(onChange).toHaveBeenCalled();
    expect(requests.filter(isEvents)).toHaveLength(2);
    expect(requests[1].headers.get("Authorization")).toBe("Bearer tok-9");
    expect(result.current.connected).toBe(true);
    unmount();
  });

  it("shows why a refused stream is off (HTTP 401), does not retry it and polls instead", async () => {
    vi.useFakeTimers();
    setToken("wrong");
    const { requests } = stubFetch((r) =>
      isEvents(r) ? json({ detail: "invalid or expired token", code: "unauthorized" }, 401) : undefined,
    );
    const onChange = vi.fn();
    const { result, unmount } = renderHook(() => useRunEvents(7, onChange));
    await act(() => vi.advanceTimersByTimeAsync(10));
    expect(result.current.connected).toBe(false);
    expect(result.current.error).toMatch(/HTTP 401/);
    expect(result.current.error).toMatch(/token/);

    await act(() => vi.advanceTimersByTimeAsync(6100));
    expect(onChange).toHaveBeenCalledTimes(2); // polled every 3 s
    expect(requests.filter(isEvents)).toHaveLength(1); // a refused stream is not retried
    unmount();
  });
});
