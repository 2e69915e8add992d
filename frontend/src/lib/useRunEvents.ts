import { useEffect, useRef, useState } from "react";
import { api } from "../api/client";

export interface LiveIteration {
  index: number;
  status?: string;
  progress?: number;
  steps_done?: number;
}

export interface LiveState {
  connected: boolean;
  status?: string;
  currentIteration?: number;
  iterations: Record<number, LiveIteration>;
}

const TERMINAL = ["stopped", "done", "failed"];
const num = (v: unknown): number | undefined => (typeof v === "number" && Number.isFinite(v) ? v : undefined);

/**
 * Follow a run's server-sent events (`event: run` {status, current_iteration, error} and
 * `event: iteration` {index, status, progress, steps_done}). Each event updates the live state and a
 * status change calls `onChange` (throttled) so that pages refetch what changed. EventSource
 * reconnects by itself; while it is down the page polls instead. Closed once the run has ended.
 */
export function useRunEvents(runId: number | null, onChange: () => void): LiveState {
  const [live, setLive] = useState<LiveState>({ connected: false, iterations: {} });
  const [ended, setEnded] = useState(false);
  const cb = useRef(onChange);
  cb.current = onChange;

  useEffect(() => {
    if (runId === null || ended || typeof EventSource === "undefined") return;
    let timer: ReturnType<typeof setTimeout> | null = null;
    const kick = () => {
      if (timer) return;
      timer = setTimeout(() => {
        timer = null;
        cb.current();
      }, 300);
    };
    const seen = new Map<number, string | undefined>();
    const es = new EventSource(api.eventsUrl(runId));
    const parse = (ev: MessageEvent): Record<string, unknown> => {
      try {
        return JSON.parse(ev.data);
      } catch {
        return {};
      }
    };
    es.addEventListener("iteration", ((ev: MessageEvent) => {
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
    }) as EventListener);
    es.addEventListener("run", ((ev: MessageEvent) => {
      const d = parse(ev);
      const status = typeof d.status === "string" ? d.status : undefined;
      setLive((s) => ({ ...s, connected: true, status, currentIteration: num(d.current_iteration) }));
      kick();
      if (status && TERMINAL.includes(status)) {
        es.close();
        setEnded(true);
      }
    }) as EventListener);
    es.onopen = () => setLive((s) => ({ ...s, connected: true }));
    es.onerror = () => setLive((s) => ({ ...s, connected: false }));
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
