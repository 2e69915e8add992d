// Step-range selection rules shared by dragging, Shift-click, edge resizing and the keyboard. Ranges
// are inclusive [start_step, end_step] over action steps 0..length-1 and never span more than `maxLen`
// (the run's l) steps. One rule everywhere: the edge being moved follows the pointer or the key, the
// other edge (the anchor) stays, and the moved edge stops l steps from the anchor (`clamped` says so).
import type { NewMark } from "../api/types";

/** A selected range of steps, named as a mark names its steps (the API's MarkIn). */
export type StepRange = Pick<NewMark, "start_step" | "end_step">;

/** A range and whether the l limit shortened it. */
export interface Limited {
  range: StepRange;
  clamped: boolean;
}

export function clampStep(step: number, length: number): number {
  return Math.max(0, Math.min(length - 1, Math.round(step)));
}

/** The range from `anchor` towards `target`, stopped at most maxLen steps from the anchor. */
export function limitedRange(anchor: number, target: number, maxLen: number, length: number): Limited {
  const a = clampStep(anchor, length);
  let t = clampStep(target, length);
  const span = Math.max(1, maxLen) - 1;
  let clamped = false;
  if (t > a + span) {
    t = a + span;
    clamped = true;
  }
  if (t < a - span) {
    t = a - span;
    clamped = true;
  }
  return { range: { start_step: Math.min(a, t), end_step: Math.max(a, t) }, clamped };
}

/** The range a drag from `anchor` to `target` selects, shortened towards the target to at most maxLen. */
export function dragRange(anchor: number, target: number, maxLen: number, length: number): StepRange {
  return limitedRange(anchor, target, maxLen, length).range;
}

/**
 * `[` : the range starts at `step`, anchored at the current end. A start after the end turns the
 * old end into the start (`]` pressed before `[` keeps the range instead of collapsing it).
 */
export function withStartL(sel: StepRange | null, step: number, maxLen: number, length: number): Limited {
  const s = clampStep(step, length);
  if (!sel) return { range: { start_step: s, end_step: s }, clamped: false };
  return limitedRange(sel.end_step, s, maxLen, length);
}

/** `]` : the range ends at `step`, anchored at the current start (an end before the start: see withStartL). */
export function withEndL(sel: StepRange | null, step: number, maxLen: number, length: number): Limited {
  const e = clampStep(step, length);
  if (!sel) return { range: { start_step: e, end_step: e }, clamped: false };
  return limitedRange(sel.start_step, e, maxLen, length);
}

export const withStart = (sel: StepRange | null, step: number, maxLen: number, length: number): StepRange =>
  withStartL(sel, step, maxLen, length).range;
export const withEnd = (sel: StepRange | null, step: number, maxLen: number, length: number): StepRange =>
  withEndL(sel, step, maxLen, length).range;

/** Shift-click: grow (or shrink) the range to `step`, anchored at the edge farther from it. */
export function extendTo(sel: StepRange | null, step: number, maxLen: number, length: number): Limited {
  const s = clampStep(step, length);
  if (!sel) return { range: { start_step: s, end_step: s }, clamped: false };
  const anchor = Math.abs(s - sel.start_step) >= Math.abs(s - sel.end_step) ? sel.start_step : sel.end_step;
  return limitedRange(anchor, s, maxLen, length);
}

export function rangeLength(r: StepRange): number {
  return r.end_step - r.start_step + 1;
}

export function inRange(r: StepRange | null | undefined, step: number): boolean {
  return !!r && step >= r.start_step && step <= r.end_step;
}

export const sameRange = (a: StepRange | null | undefined, b: StepRange | null | undefined): boolean =>
  (!a && !b) || (!!a && !!b && a.start_step === b.start_step && a.end_step === b.end_step);
