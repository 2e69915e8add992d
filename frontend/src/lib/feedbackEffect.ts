import type { Iteration, Step, Trajectory } from "../api/types";

// What an iteration's feedback did, as the worker stores it in `metrics.feedback` after the R_s refit:
// λ·R_s on each mark's steps before and after (`mark_effects`), and per marked / unmarked step of the
// summary plus the summary's shaped return under each R_s (`effect`). "Before" is the R_s the
// iteration trained with (0 before any feedback), "after" the one refitted from its marks.

type Dict = Record<string, unknown>;
const num = (v: unknown): number | null => (typeof v === "number" && Number.isFinite(v) ? v : null);
const dict = (v: unknown): Dict | null => (v && typeof v === "object" && !Array.isArray(v) ? (v as Dict) : null);

export interface MarkEffect {
  markId: number;
  steps: number;
  before: number;
  after: number;
}

export interface IterationEffect {
  iteration: number;
  markedSteps: number;
  markedBefore: number | null;
  markedAfter: number | null;
  unmarkedBefore: number | null;
  unmarkedAfter: number | null;
  shapedBefore: number | null;
  shapedAfter: number | null;
}

const feedbackOf = (it: Pick<Iteration, "metrics"> | undefined | null): Dict | null => dict(dict(it?.metrics)?.feedback);

/** The change on each marked range of the iteration, by mark id (empty before the refit). */
export function markEffects(it: Pick<Iteration, "metrics"> | undefined | null): Map<number, MarkEffect> {
  const out = new Map<number, MarkEffect>();
  const list = feedbackOf(it)?.mark_effects;
  if (!Array.isArray(list)) return out;
  for (const raw of list) {
    const e = dict(raw);
    const id = num(e?.mark_id);
    const before = num(e?.before);
    const after = num(e?.after);
    if (id === null || before === null || after === null) continue;
    out.set(id, { markId: id, steps: num(e?.steps) ?? 0, before, after });
  }
  return out;
}

/** Per iteration with a refit: λ·R_s per marked and unmarked step and the shaped return, before and after. */
export function iterationEffects(iterations: Pick<Iteration, "index" | "metrics">[]): IterationEffect[] {
  return [...iterations]
    .sort((a, b) => a.index - b.index)
    .flatMap((it) => {
      const e = dict(feedbackOf(it)?.effect);
      if (!e) return [];
      return [{
        iteration: it.index,
        markedSteps: num(e.marked_steps) ?? 0,
        markedBefore: num(e.marked_before),
        markedAfter: num(e.marked_after),
        unmarkedBefore: num(e.unmarked_before),
        unmarkedAfter: num(e.unmarked_after),
        shapedBefore: num(e.shaped_return_before),
        shapedAfter: num(e.shaped_return_after),
      }];
    });
}

/** Σ of one per-step field over a trajectory; null when no step has it. */
export function stepSum(steps: Step[], key: "shaping" | "shaping_before" | "env_reward"): number | null {
  let any = false;
  let s = 0;
  for (const st of steps) {
    const v = num(st[key]);
    if (v !== null) {
      any = true;
      s += v;
    }
  }
  return any ? s : null;
}

/** The shaped return Σ (R_env + λ·R_s) of a trajectory under the R_s before (in force) or after the refit. */
export function shapedReturn(t: Trajectory, which: "before" | "after"): number | null {
  const env = stepSum(t.steps, "env_reward") ?? 0;
  const s = stepSum(t.steps, which === "before" ? "shaping_before" : "shaping");
  if (which === "after" && s === null) return null;
  return env + (s ?? 0);
}

/** A signed number for a change (+0.12 / −0.30). */
export const signed = (v: number, digits = 2) => `${v > 0 ? "+" : v < 0 ? "−" : "±"}${Math.abs(v).toFixed(digits)}`;
/** A number with a real minus sign. */
export const fmtShaping = (v: number | null | undefined, digits = 3) =>
  typeof v === "number" && Number.isFinite(v) ? `${v < 0 ? "−" : ""}${Math.abs(v).toFixed(digits)}` : "–";
