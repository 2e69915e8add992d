import { useEffect, useRef, useState } from "react";
import type { ErrorEvent } from "eventsource";
import { api } from "../api/client";
import { statusText } from "../api/errors";

export interface LiveIteration {
  index: number;
  status?: string;
  progress?: number;
  steps_done?: number;
}

export interface LiveState {
  connected: boolean;
  /** Set when the server refused the stream (e.g. HTTP 401): no reconnecting, the page polls instead. */
  error?: string | null;
  status?: string;
  currentIteration?: number;
  iterations: Record<number, LiveIteration>;
}

const TERMINAL = ["stopped", "done", "failed"];
const num = (v: unknown): number | undefined => (typeof v === "number" && Number.isFinite(v) ? v : undefined);

const refused = (code: number | undefined) =>
  code ? `Live updates are off (HTTP ${code}: ${statusText(code)}); refreshing every few seconds instead.` : "Live updates are off; refreshing every few seconds instead.";

/**
 * Follow a run's server-sent events (`event: run` {status, current_iteration, error} and
 * `event: iteration` {index, status, progress, steps_done}). Each event updates the live state and a
 * status change calls `onChange` (throttled) so that pages refetch what changed. The stream is read
 * with fetch (`api.openEvents`, which sends the bearer token in token mode) and reconnects by itself
 * after a drop; while it is down, or after the server refused it, the page polls instead. Closed once
 * the run has ended and when the component unmounts.
 */
export function useRunEvents(runId: number | null, onChange: () => void): LiveState {
  const [live, setLive] = useState<LiveState>({ connected: false, iterations: {} });
  const [ended, setEnded] = useState(false);
  const cb = useRef(onChange);
  cb.current = onChange;

  useEffect(() => {
    if (runId === null || ended) return;
    let timer: ReturnType<typeof setTimeout> | null = null;
    const kick = () => {
      if (timer) return;
      timer = setTimeout(() => {
        timer = null;
        cb.current();
      }, 300);
    };
    const seen = new Map<number, string | undefined>();
    const es = api.openEvents(runId);
    const parse = (ev: MessageEvent): Record<string, unknown> => {
      try {
        return JSON.parse(ev.data);
      } catch {
        return {};
      }
    };
    es.addEventListener("iteration", (ev: MessageEvent) => {
      const d = parse(ev);
      const index = num(d.index);
      if (index === undefined) return;
      const status = typeof d.status === "string" ? d.status : undefined;
      setLive((s) => ({
        ...s,
        connected: true,
        iterations: { ...s.iterations, [index]: { index, status, progress: num(d.progress), steps_done: num(d.steps_done) } },
      }));
      if (seen.get(index) !== status) {
        seen.set(index, status);
        kick();
      }
    });
    es.addEventListener("run", (ev: MessageEvent) => {
      const d = parse(ev);
      const status = typeof d.status === "string" ? d.status : undefined;
      setLive((s) => ({ ...s, connected: true, status, currentIteration: num(d.current_iteration) }));
      if (status && TERMINAL.includes(status)) {
        // refetch now: ending the stream runs the cleanup below, which would drop a pending kick
        if (timer) clearTimeout(timer);
        timer = null;
        es.close();
        setEnded(true);
        cb.current();
      } else {
        kick();
      }
    });
    es.onopen = () => setLive((s) => ({ ...s, connected: true, error: null }));
    // still CONNECTING: the stream dropped and reconnects by itself; CLOSED: the server refused it
    es.onerror = (ev: ErrorEvent) => {
      const failed = es.readyState === es.CLOSED;
      setLive((s) => ({ ...s, connected: false, error: failed ? refused(ev.code) : s.error }));
    };
    return () => {
      es.close();
      if (timer) clearTimeout(timer);
    };
  }, [runId, ended]);

  // poll as a fallback while the event stream is down (not after the run has ended)
  useEffect(() => {
    if (runId === null || live.connected || ended) return;
    const t = setInterval(() => cb.current(), 3000);
    return () => clearInterval(t);
  }, [runId, live.connected, ended]);

  return live;
}
