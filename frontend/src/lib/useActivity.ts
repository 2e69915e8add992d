import { useEffect, useState } from "react";
import { api } from "../api/client";
import type { Activity } from "../api/types";

/**
 * What the run is doing now (GET /runs/{id}/activity), read every `everyMs` while `active` (the run
 * still trains or waits for a worker) and again whenever `tick` changes (a live event came in).
 */
export function useActivity(runId: number, active: boolean, tick: unknown, everyMs = 2000): Activity | null {
  const [a, setA] = useState<Activity | null>(null);
  useEffect(() => {
    let gone = false;
    let timer: ReturnType<typeof setTimeout> | null = null;
    const read = async () => {
      try {
        const got = await api.getActivity(runId);
        if (!gone) setA(got);
      } catch {
        // a failed read leaves the last one shown; the next tick tries again
      }
      if (!gone && active) timer = setTimeout(read, everyMs);
    };
    void read();
    return () => {
      gone = true;
      if (timer) clearTimeout(timer);
    };
  }, [runId, active, tick, everyMs]);
  return a;
}
