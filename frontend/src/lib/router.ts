import { useEffect, useState } from "react";

export type Route =
  | { page: "runs" }
  | { page: "new" }
  | { page: "run"; runId: number }
  | { page: "review"; runId: number; iteration: number };

export function parseHash(hash: string): Route {
  const path = hash.replace(/^#\/?/, "").split("?")[0];
  const parts = path.split("/").filter(Boolean);
  if (parts[0] === "new") return { page: "new" };
  if (parts[0] === "runs" && parts[1] && /^\d+$/.test(parts[1])) {
    const runId = Number(parts[1]);
    if (parts[2] === "iterations" && parts[3] && /^\d+$/.test(parts[3])) return { page: "review", runId, iteration: Number(parts[3]) };
    return { page: "run", runId };
  }
  return { page: "runs" };
}

export const href = {
  runs: () => "#/runs",
  newRun: () => "#/new",
  run: (id: number) => `#/runs/${id}`,
  review: (id: number, i: number) => `#/runs/${id}/iterations/${i}`,
};

export function navigate(to: string) {
  window.location.hash = to.replace(/^#/, "");
}

export function useRoute(): Route {
  const [route, setRoute] = useState<Route>(() => parseHash(window.location.hash));
  useEffect(() => {
    const on = () => setRoute(parseHash(window.location.hash));
    window.addEventListener("hashchange", on);
    return () => window.removeEventListener("hashchange", on);
  }, []);
  return route;
}
