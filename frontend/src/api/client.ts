// The one place that talks to the backend. Components import these functions (easy to mock in tests).
import { ApiError, messageFromBody } from "./errors";
import type {
  EnvInfo,
  Iteration,
  Mark,
  NewMark,
  NewRun,
  RuleValidation,
  Run,
  Trajectory,
} from "./types";

export const API_BASE = "/api/v1";

let token: string | null =
  typeof localStorage !== "undefined" ? localStorage.getItem("iters.token") : null;
export function setToken(t: string | null) {
  token = t;
  if (typeof localStorage !== "undefined") {
    if (t) localStorage.setItem("iters.token", t);
    else localStorage.removeItem("iters.token");
  }
}

async function request<T>(method: string, path: string, body?: unknown, signal?: AbortSignal): Promise<T> {
  const headers: Record<string, string> = { Accept: "application/json" };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (token) headers.Authorization = `Bearer ${token}`;
  let res: Response;
  try {
    res = await fetch(API_BASE + path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      signal,
    });
  } catch (e) {
    if ((e as Error).name === "AbortError") throw e;
    throw new ApiError(0, messageFromBody(0, null));
  }
  const text = await res.text();
  let data: unknown = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!res.ok) throw new ApiError(res.status, messageFromBody(res.status, data), data);
  return data as T;
}

/** Lists may come back bare or paginated ({items, total}). */
function items<T>(data: unknown): T[] {
  if (Array.isArray(data)) return data as T[];
  if (data && typeof data === "object") {
    const o = data as Record<string, unknown>;
    for (const key of ["items", "results", "data", "runs", "envs", "iterations", "trajectories", "marks"]) {
      if (Array.isArray(o[key])) return o[key] as T[];
    }
  }
  return [];
}

export const api = {
  listEnvs: async (): Promise<EnvInfo[]> => items<EnvInfo>(await request("GET", "/envs")),
  listRuns: async (): Promise<Run[]> => items<Run>(await request("GET", "/runs?limit=100")),
  getRun: (id: number) => request<Run>("GET", `/runs/${id}`),
  createRun: (body: NewRun) => request<Run>("POST", "/runs", body),
  stopRun: (id: number) => request<Run>("POST", `/runs/${id}/stop`),
  listIterations: async (id: number): Promise<Iteration[]> =>
    items<Iteration>(await request("GET", `/runs/${id}/iterations?limit=1000`)),
  getIteration: (id: number, i: number) => request<Iteration>("GET", `/runs/${id}/iterations/${i}`),
  listTrajectories: async (id: number, i: number): Promise<Trajectory[]> =>
    items<Trajectory>(await request("GET", `/runs/${id}/iterations/${i}/trajectories`)),
  listMarks: async (id: number, i: number): Promise<Mark[]> =>
    items<Mark>(await request("GET", `/runs/${id}/iterations/${i}/marks`)),
  addMark: (id: number, i: number, mark: NewMark) =>
    request<Mark>("POST", `/runs/${id}/iterations/${i}/marks`, mark),
  deleteMark: (id: number, i: number, markId: number) =>
    request<unknown>("DELETE", `/runs/${id}/iterations/${i}/marks/${markId}`),
  submit: (id: number, i: number) => request<unknown>("POST", `/runs/${id}/iterations/${i}/submit`),
  validateRule: (
    body: { rule: string; env: string; run_id?: number; iteration?: number; trajectory_id?: number },
    signal?: AbortSignal,
  ) => request<RuleValidation>("POST", "/rules/validate", body, signal),
  eventsUrl: (id: number) => `${API_BASE}/runs/${id}/events`,
};

export type Api = typeof api;
