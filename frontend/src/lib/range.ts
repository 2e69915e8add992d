// Step-range selection rules shared by dragging, Shift-click, edge resizing and the keyboard. Ranges
// are inclusive [start, end] over action steps 0..length-1 and never span more than `maxLen` (the
// run's l) steps. One rule everywhere: the edge being moved follows the pointer or the key, the other
// edge (the anchor) stays, and the moved edge stops l steps from the anchor (`clamped` says so).

export interface Range {
  start: number;
  end: number;
}

/** A range and whether the l limit shortened it. */
export interface Limited {
  range: Range;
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
  return { range: { start: Math.min(a, t), end: Math.max(a, t) }, clamped };
}

/** The range a drag from `anchor` to `target` selects, shortened towards the target to at most maxLen. */
export function dragRange(anchor: number, target: number, maxLen: number, length: number): Range {
  return limitedRange(anchor, target, maxLen, length).range;
}

/**
 * `[` : the range starts at `step`, anchored at the current end. A start after the end turns the
 * old end into the start (`]` pressed before `[` keeps the range instead of collapsing it).
 */
export function withStartL(sel: Range | null, step: number, maxLen: number, length: number): Limited {
  const s = clampStep(step, length);
  if (!sel) return { range: { start: s, end: s }, clamped: false };
  return limitedRange(sel.end, s, maxLen, length);
}

/** `]` : the range ends at `step`, anchored at the current start (an end before the start: see withStartL). */
export function withEndL(sel: Range | null, step: number, maxLen: number, length: number): Limited {
  const e = clampStep(step, length);
  if (!sel) return { range: { start: e, end: e }, clamped: false };
  return limitedRange(sel.start, e, maxLen, length);
}

export const withStart = (sel: Range | null, step: number, maxLen: number, length: number): Range =>
  withStartL(sel, step, maxLen, length).range;
export const withEnd = (sel: Range | null, step: number, maxLen: number, length: number): Range =>
  withEndL(sel, step, maxLen, length).range;

/** Shift-click: grow (or shrink) the range to `step`, anchored at the edge farther from it. */
export function extendTo(sel: Range | null, step: number, maxLen: number, length: number): Limited {
  const s = clampStep(step, length);
  if (!sel) return { range: { start: s, end: s }, clamped: false };
  const anchor = Math.abs(s - sel.start) >= Math.abs(s - sel.end) ? sel.start : sel.end;
  return limitedRange(anchor, s, maxLen, length);
}

export function rangeLength(r: Range): number {
  return r.end - r.start + 1;
}

export function inRange(r: Range | null | undefined, step: number): boolean {
  return !!r && step >= r.start && step <= r.end;
}

export const sameRange = (a: Range | null | undefined, b: Range | null | undefined): boolean =>
  (!a && !b) || (!!a && !!b && a.start === b.start && a.end === b.end);
