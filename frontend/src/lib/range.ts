// Step-range selection rules shared by dragging and the keyboard. Ranges are inclusive [start, end]
// over action steps 0..length-1 and never span more than `maxLen` (the run's l) steps.

export interface Range {
  start: number;
  end: number;
}

export function clampStep(step: number, length: number): number {
  return Math.max(0, Math.min(length - 1, Math.round(step)));
}

/** The range a drag from `anchor` to `target` selects, shortened towards the target to at most maxLen. */
export function dragRange(anchor: number, target: number, maxLen: number, length: number): Range {
  const a = clampStep(anchor, length);
  let t = clampStep(target, length);
  const span = Math.max(1, maxLen) - 1;
  if (t > a + span) t = a + span;
  if (t < a - span) t = a - span;
  return { start: Math.min(a, t), end: Math.max(a, t) };
}

/** `[` : the range starts at `step`; the end is kept when it still makes a valid range, else moved. */
export function withStart(sel: Range | null, step: number, maxLen: number, length: number): Range {
  const s = clampStep(step, length);
  if (!sel || sel.end < s) return { start: s, end: s };
  const end = Math.min(sel.end, s + Math.max(1, maxLen) - 1);
  return { start: s, end };
}

/** `]` : the range ends at `step`; the start is kept when it still makes a valid range, else moved. */
export function withEnd(sel: Range | null, step: number, maxLen: number, length: number): Range {
  const e = clampStep(step, length);
  if (!sel || sel.start > e) return { start: e, end: e };
  const start = Math.max(sel.start, e - Math.max(1, maxLen) + 1);
  return { start, end: e };
}

export function rangeLength(r: Range): number {
  return r.end - r.start + 1;
}

export function inRange(r: Range | null | undefined, step: number): boolean {
  return !!r && step >= r.start && step <= r.end;
}
