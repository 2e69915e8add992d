import type { Iteration, Run } from "../api/types";

type Dict = Record<string, unknown>;
const num = (v: unknown): number | null => (typeof v === "number" && Number.isFinite(v) ? v : null);

function pick(d: Dict | undefined | null, keys: string[]): number | null {
  if (!d) return null;
  for (const k of keys) {
    const v = num(d[k]);
    if (v !== null) return v;
  }
  for (const nest of ["final", "eval", "evaluation", "metrics", "task", "feedback"]) {
    const inner = d[nest];
    if (inner && typeof inner === "object") {
      const v = pick(inner as Dict, keys);
      if (v !== null) return v;
    }
  }
  return null;
}

export const ENV_KEYS = ["env_return", "mean_env_return", "return_env", "r_env", "env_reward"];
export const TRUE_KEYS = ["true_return", "mean_true_return", "return_true", "r_true", "true_reward"];
export const MARK_KEYS = ["n_marks", "marks", "n_marks", "marks_count", "num_marks"];

export interface ConvergenceRow {
  iteration: number;
  env: number | null;
  true: number | null;
  metric: number | null;
  marks: number | null;
}

export function convergenceRows(iterations: Iteration[], metric: string | null | undefined): ConvergenceRow[] {
  return [...iterations]
    .sort((a, b) => a.index - b.index)
    .map((it) => ({
      iteration: it.index,
      env: pick(it.metrics, ENV_KEYS),
      true: pick(it.metrics, TRUE_KEYS),
      metric: metric ? pick(it.metrics, [metric, `mean_${metric}`]) : null,
      marks: num(it.marks_count) ?? pick(it.metrics, MARK_KEYS),
    }));
}

export interface Reference {
  label: string;
  env: number | null;
  true: number | null;
  metric: number | null;
}

/** M_env / M_true reference values when the run (or its iterations' metrics) carries them. */
export function references(run: Run | undefined, iterations: Iteration[], metric: string | null | undefined): Reference[] {
  const out: Reference[] = [];
  const fromDict = (label: string, d: Dict | null | undefined) => {
    if (!d) return;
    const r = {
      label,
      env: pick(d, ENV_KEYS),
      true: pick(d, TRUE_KEYS),
      metric: metric ? pick(d, [metric, `mean_${metric}`]) : null,
    };
    if (r.env !== null || r.true !== null || r.metric !== null) out.push(r);
  };
  const b = (run?.baselines ?? null) as Dict | null;
  const last = [...iterations].reverse().find((it) => it.metrics && (it.metrics as Dict).baselines);
  const fromIt = last ? ((last.metrics as Dict).baselines as Dict) : null;
  for (const [key, label] of [
    ["m_env", "M_env"],
    ["m_true", "M_true"],
  ] as const) {
    fromDict(label, ((b?.[key] ?? fromIt?.[key]) as Dict) ?? null);
  }
  return out;
}
