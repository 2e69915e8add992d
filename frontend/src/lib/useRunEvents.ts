import { useEffect, useRef, useState } from "react";
import { api } from "../api/client";

export interface LiveState {
  connected: boolean;
  status?: string;
  iteration?: number;
  iterationStatus?: string;
  progress?: number;
  stepsDone?: number;
  lastEvent?: string;
}

function num(v: unknown): number | undefined {
  return typeof v === "number" && Number.isFinite(v) ? v : undefined;
}

/**
 * Follow a run's server-sent events. Every event updates the live state it carries (status,
 * iteration, progress) and calls `onChange` (throttled) so that pages refetch what changed.
 * EventSource reconnects by itself; while disconnected the page falls back to polling.
 */
export function useRunEvents(runId: number | null, onChange: () => void): LiveState {
  const [live, setLive] = useState<LiveState>({ connected: false });
  const cb = useRef(onChange);
  cb.current = onChange;

  useEffect(() => {
    if (runId === null || typeof EventSource === "undefined") return;
    let timer: ReturnType<typeof setTimeout> | null = null;
    const kick = () => {
      if (timer) return;
      timer = setTimeout(() => {
        timer = null;
        cb.current();
      }, 400);
    };
    const es = new EventSource(api.eventsUrl(runId));
    const handle = (type: string) => (ev: MessageEvent) => {
      let data: Record<string, unknown> = {};
      try {
        data = JSON.parse(ev.data);
      } catch {
        /* keep-alives and plain text */
      }
      const it = (data.iteration && typeof data.iteration === "object" ? data.iteration : data) as Record<string, unknown>;
      setLive((s) => ({
        connected: true,
        lastEvent: type,
        status: typeof data.run_status === "string" ? data.run_status : typeof data.status === "string" && type.startsWith("run") ? data.status : s.status,
        iteration: num(it.index) ?? num(data.iteration) ?? num(data.current_iteration) ?? s.iteration,
        iterationStatus:
          typeof it.status === "string" && !type.startsWith("run") ? (it.status as string) : typeof data.iteration_status === "string" ? data.iteration_status : s.iterationStatus,
        progress: num(it.progress) ?? num(data.progress) ?? s.progress,
        stepsDone: num(it.steps_done) ?? num(data.steps_done) ?? s.stepsDone,
      }));
      if (type !== "progress" || Math.random() < 0.2) kick();
    };
    es.onopen = () => setLive((s) => ({ ...s, connected: true }));
    es.onerror = () => setLive((s) => ({ ...s, connected: false }));
    es.onmessage = handle("message");
    for (const t of ["progress", "status", "run", "run_status", "iteration", "iteration_status", "trajectories", "marks", "metrics", "snapshot"]) {
      es.addEventListener(t, handle(t) as EventListener);
    }
    return () => {
      es.close();
      if (timer) clearTimeout(timer);
    };
  }, [runId]);

  // poll as a fallback while the event stream is down
  useEffect(() => {
    if (runId === null || live.connected) return;
    const t = setInterval(() => cb.current(), 3000);
    return () => clearInterval(t);
  }, [runId, live.connected]);

  return live;
}
