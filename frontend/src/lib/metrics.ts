import type { Iteration } from "../api/types";

type Dict = Record<string, unknown>;
const num = (v: unknown): number | null => (typeof v === "number" && Number.isFinite(v) ? v : null);
/** A finite number stored under `key` (the worker's evaluation writes env_return, true_return and each task metric). */
const field = (d: Dict | null | undefined, key: string | null | undefined): number | null =>
  d && key ? num(d[key]) : null;

export interface ConvergenceRow {
  iteration: number;
  env: number | null;
  true: number | null;
  metric: number | null;
  marks: number | null;
}

/** One row per iteration, in order: its evaluation (IterationOut.metrics) and how many marks it got. */
export function convergenceRows(iterations: Iteration[], metric: string | null | undefined): ConvergenceRow[] {
  return [...iterations]
    .sort((a, b) => a.index - b.index)
    .map((it) => ({
      iteration: it.index,
      env: field(it.metrics, "env_return"),
      true: field(it.metrics, "true_return"),
      metric: field(it.metrics, metric),
      marks: num(it.marks_count),
    }));
}

export interface Reference {
  label: string;
  env: number | null;
  true: number | null;
  metric: number | null;
}

/** M_env / M_true reference values: the worker stores them in the first iteration's `metrics.baselines`
 * when the run asked for them (`evaluate_baselines`). */
export function references(iterations: Iteration[], metric: string | null | undefined): Reference[] {
  const withBaselines = iterations.find((it) => it.metrics && (it.metrics as Dict).baselines);
  const baselines = withBaselines ? ((withBaselines.metrics as Dict).baselines as Dict) : null;
  const out: Reference[] = [];
  for (const [key, label] of [
    ["m_env", "M_env"],
    ["m_true", "M_true"],
  ] as const) {
    const d = (baselines?.[key] ?? null) as Dict | null;
    const r = { label, env: field(d, "env_return"), true: field(d, "true_return"), metric: field(d, metric) };
    if (r.env !== null || r.true !== null || r.metric !== null) out.push(r);
  }
  return out;
}
