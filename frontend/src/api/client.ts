// The one place that talks to the backend: openapi-fetch typed by the generated schema
// (`npm run gen:api` regenerates src/api/schema.d.ts from openapi.json). Components import `api`
// (easy to mock in tests) and get the UI's domain types (types.ts) back.
import { EventSource } from "eventsource";
import createClient, { type Middleware } from "openapi-fetch";
import { ApiError, messageFromBody } from "./errors";
import type { components, paths } from "./schema";
import type { Activity, Artifact, BranchFamily, EnvDefaults, EnvInfo, EnvSpeed, Iteration, Mark, MarkPatch, MarkPreview, NewMark, NewRun, RevertResult, RuleValidateIn, RuleValidation, Run, Trajectory } from "./types";

type S = components["schemas"];
export const API_BASE = "/api/v1";

let token: string | null = typeof localStorage !== "undefined" ? localStorage.getItem("iters.token") : null;
export function getToken(): string | null {
  return token;
}
export function setToken(t: string | null) {
  token = t;
  if (typeof localStorage !== "undefined") {
    if (t) localStorage.setItem("iters.token", t);
    else localStorage.removeItem("iters.token");
  }
}

/** The headers that authenticate a request: `Authorization: Bearer …` in token mode, none in local mode. */
export function authHeaders(): Record<string, string> {
  return token ? { Authorization: `Bearer ${token}` } : {};
}

const auth: Middleware = {
  onRequest({ request }) {
    for (const [name, value] of Object.entries(authHeaders())) request.headers.set(name, value);
    return request;
  },
};

// relative to the page's origin: the backend serves the built app and the API on one URL.
// fetch is looked up per request (not captured once), so tests can stub the global.
const client = createClient<paths>({
  baseUrl: typeof window !== "undefined" ? window.location.origin : "",
  fetch: (request: Request) => globalThis.fetch(request),
});
client.use(auth);

type Answer<T> = { data?: T; error?: unknown; response: Response };

/** Await an openapi-fetch answer: the answer on success, an ApiError with readable words otherwise. */
async function send<T>(p: Promise<Answer<T>>): Promise<Answer<T>> {
  let res: Answer<T>;
  try {
    res = await p;
  } catch (e) {
    if ((e as Error)?.name === "AbortError") throw e;
    throw new ApiError(0, messageFromBody(0, null));
  }
  if (!res.response.ok) throw new ApiError(res.response.status, messageFromBody(res.response.status, res.error), res.error);
  return res;
}

/** Unwrap an openapi-fetch answer: data on success, an ApiError with readable words otherwise. */
async function call<T>(p: Promise<Answer<T>>): Promise<T> {
  return (await send(p)).data as T;
}

/**
 * The file name of a `Content-Disposition: attachment; filename="…"` header (RFC 6266; the
 * RFC 5987 `filename*=UTF-8''…` form wins), without any directory part; null if there is none.
 */
export function filenameFromDisposition(header: string | null | undefined): string | null {
  if (!header) return null;
  const clean = (name: string): string | null => {
    const base = name.split(/[/\\]/).pop()?.replace(/[\u0000-\u001f\u007f]/g, "").trim() ?? "";
    return base && base !== "." && base !== ".." ? base : null;
  };
  const extended = /filename\*\s*=\s*([\w!#$%&+^`{}~.-]*)'[^']*'([^;\s]+)/i.exec(header);
  if (extended) {
    try {
      const name = clean(decodeURIComponent(extended[2]));
      if (name) return name;
    } catch {
      /* malformed percent-encoding: fall back to the plain parameter */
    }
  }
  const plain = /(?:^|;)\s*filename\s*=\s*(?:"((?:\\.|[^"\\])*)"|([^;]*))/i.exec(header);
  if (!plain) return null;
  return clean(plain[1] !== undefined ? plain[1].replace(/\\(.)/g, "$1") : plain[2]);
}

/** A file the API sent for download: its contents and the name to save it under. */
export interface DownloadedFile {
  blob: Blob;
  filename: string;
}

export type ExportFormat = "json" | "csv";
export type ExportTable = "marks" | "iterations" | "params";

// The domain types are the generated ones (types.ts); these only rename or narrow what the API types loosely.
const toEnv = (e: S["EnvOut"]): EnvInfo => ({ ...e, defaults: e.defaults as EnvDefaults });
const toRun = (r: S["RunOut"]): Run => r;
const toIteration = (i: S["IterationOut"]): Iteration => ({ ...i, marks_count: i.n_marks });
const toRule = (v: S["RuleValidateOut"]): RuleValidation => ({
  valid: v.valid,
  matching_steps: v.matching_steps ?? null,
  description: v.valid ? (v.description ?? null) : null,
  error: v.valid ? null : { message: v.error ?? "This rule is not valid.", line: v.location?.line, column: v.location?.column, pos: v.location?.pos },
});
const runPath = (id: number) => ({ path: { run_id: id } });
const eventsPath = (id: number) => `${API_BASE}/runs/${id}/events`;
const itPath = (id: number, i: number) => ({ path: { run_id: id, index: i } });

export const api = {
  listEnvs: async (): Promise<EnvInfo[]> => (await call(client.GET("/api/v1/envs"))).map(toEnv),
  listRuns: async (): Promise<Run[]> =>
    (await call(client.GET("/api/v1/runs", { params: { query: { limit: 200 } } }))).items.map(toRun),
  getRun: async (id: number) => toRun(await call(client.GET("/api/v1/runs/{run_id}", { params: runPath(id) }))),
  createRun: async (body: NewRun) => toRun(await call(client.POST("/api/v1/runs", { body: { ...body, name: body.name ?? "" } }))),
  stopRun: async (id: number) => toRun(await call(client.POST("/api/v1/runs/{run_id}/stop", { params: runPath(id) }))),
  /** Resume a stopped or failed run where it stood (409 for a done run). */
  resumeRun: async (id: number) => toRun(await call(client.POST("/api/v1/runs/{run_id}/resume", { params: runPath(id) }))),
  /** Delete a stopped/done/failed run with its iterations and marks (409 with the reason otherwise). */
  deleteRun: async (id: number): Promise<void> => {
    await call(client.DELETE("/api/v1/runs/{run_id}", { params: runPath(id) }));
  },
  getActivity: async (id: number): Promise<Activity> => call(client.GET("/api/v1/runs/{run_id}/activity", { params: runPath(id) })),
  envSpeed: async (env: string): Promise<EnvSpeed> => call(client.GET("/api/v1/envs/{env}/speed", { params: { path: { env } } })),
  listIterations: async (id: number): Promise<Iteration[]> =>
    (await call(client.GET("/api/v1/runs/{run_id}/iterations", { params: runPath(id) }))).items.map(toIteration),
  getIteration: async (id: number, i: number) =>
    toIteration(await call(client.GET("/api/v1/runs/{run_id}/iterations/{index}", { params: itPath(id, i) }))),
  listTrajectories: async (id: number, i: number): Promise<Trajectory[]> =>
    (await call(client.GET("/api/v1/runs/{run_id}/iterations/{index}/trajectories", { params: itPath(id, i) }))).items,
  listMarks: async (id: number, i: number): Promise<Mark[]> =>
    (await call(client.GET("/api/v1/runs/{run_id}/iterations/{index}/marks", { params: itPath(id, i) }))).items,
  addMark: async (id: number, i: number, mark: NewMark) =>
    call(client.POST("/api/v1/runs/{run_id}/iterations/{index}/marks", { params: itPath(id, i), body: mark })),
  updateMark: async (id: number, i: number, markId: number, patch: MarkPatch): Promise<Mark> =>
    call(
      client.PATCH("/api/v1/runs/{run_id}/iterations/{index}/marks/{mark_id}", {
        params: { path: { run_id: id, index: i, mark_id: markId } },
        body: patch,
      }),
    ),
  deleteMark: async (id: number, i: number, markId: number) =>
    call(client.DELETE("/api/v1/runs/{run_id}/iterations/{index}/marks/{mark_id}", { params: { path: { run_id: id, index: i, mark_id: markId } } })),
  submit: async (id: number, i: number) => call(client.POST("/api/v1/runs/{run_id}/iterations/{index}/submit", { params: itPath(id, i) })),
  validateRule: async (body: RuleValidateIn, signal?: AbortSignal) =>
    toRule(await call(client.POST("/api/v1/rules/validate", { body, signal }))),
  /** What a drafted mark (not stored) will add: a sample of its augmented windows and what Algorithm 1 re-counts. */
  previewMark: async (id: number, i: number, mark: NewMark, signal?: AbortSignal): Promise<MarkPreview> =>
    call(client.POST("/api/v1/runs/{run_id}/iterations/{index}/marks/preview", { params: itPath(id, i), body: mark, signal })),
  /** A new run sharing this run's history up to `iteration`, awaiting its own feedback there. */
  forkRun: async (id: number, iteration: number) =>
    toRun(await call(client.POST("/api/v1/runs/{run_id}/fork", { params: runPath(id), body: { iteration } }))),
  /** Take the run back to `iteration`; its iterations as they were are kept as a new branch (`kept`). */
  revertRun: async (id: number, iteration: number): Promise<RevertResult> =>
    call(client.POST("/api/v1/runs/{run_id}/revert", { params: runPath(id), body: { iteration } })),
  /** The run and every run it is connected to by fork or revert, each with its iterations. */
  branchFamily: async (id: number): Promise<BranchFamily> =>
    call(client.GET("/api/v1/runs/{run_id}/branches", { params: runPath(id) })),
  eventsUrl: eventsPath,
  /**
   * Open the run's server-sent event stream (`event: run` / `event: iteration`, JSON data). A
   * fetch-based EventSource (the `eventsource` package), so that token mode can send the
   * Authorization header, which the browser's EventSource cannot; it reconnects by itself like
   * the browser's. Call `close()` to stop it.
   */
  openEvents: (id: number): EventSource =>
    new EventSource(eventsPath(id), {
      fetch: (url, init) => globalThis.fetch(url, { ...init, headers: { ...init.headers, ...authHeaders() } }),
    }),
  /**
   * Fetch a run's export (JSON: everything; CSV: one table) with the same auth as every other call,
   * named as the server's Content-Disposition says (fallback `run-<id>.json`, `run-<id>-<table>.csv`).
   */
  exportRun: async (id: number, format: ExportFormat, table?: ExportTable): Promise<DownloadedFile> => {
    const query = format === "csv" && table ? { format, table } : { format };
    const res = await send(
      client.GET("/api/v1/runs/{run_id}/export", { params: { path: { run_id: id }, query }, parseAs: "blob" }),
    );
    const fallback = format === "json" ? `run-${id}.json` : table ? `run-${id}-${table}.csv` : `run-${id}.csv`;
    return {
      blob: res.data as Blob,
      filename: filenameFromDisposition(res.response.headers.get("Content-Disposition")) ?? fallback,
    };
  },
  /** The run's feedback as a Parquet dataset: one row per mark with its explanation, marked steps and trajectory. */
  exportDataset: async (id: number): Promise<DownloadedFile> => {
    const res = await send(client.GET("/api/v1/runs/{run_id}/export/dataset", { params: runPath(id), parseAs: "blob" }));
    return { blob: res.data as Blob, filename: filenameFromDisposition(res.response.headers.get("Content-Disposition")) ?? `run-${id}-feedback.parquet` };
  },
  /** The run's TensorBoard event files (tar.gz; open the unpacked folder with `tensorboard --logdir`). */
  downloadTensorboard: async (id: number): Promise<DownloadedFile> => {
    const res = await send(client.GET("/api/v1/runs/{run_id}/tensorboard", { params: runPath(id), parseAs: "blob" }));
    return { blob: res.data as Blob, filename: filenameFromDisposition(res.response.headers.get("Content-Disposition")) ?? `run-${id}-tensorboard.tar.gz` };
  },
  /** The iteration's downloadable files that exist now (agent, R_s and its layout, feedback buffer), with sizes. */
  listArtifacts: async (id: number, i: number): Promise<Artifact[]> =>
    (await call(client.GET("/api/v1/runs/{run_id}/iterations/{index}/artifacts", { params: itPath(id, i) }))).items,
  /** One artifact, fetched with the same auth as every other call and named as the server says. */
  downloadArtifact: async (id: number, i: number, name: string): Promise<DownloadedFile> => {
    const res = await send(
      client.GET("/api/v1/runs/{run_id}/iterations/{index}/artifacts/{name}", {
        params: { path: { run_id: id, index: i, name } },
        parseAs: "blob",
      }),
    );
    return {
      blob: res.data as Blob,
      filename: filenameFromDisposition(res.response.headers.get("Content-Disposition")) ?? `run-${id}-iteration-${i}-${name}`,
    };
  },
};

export type Api = typeof api;
