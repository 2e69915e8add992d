import { useEffect, useRef, useState } from "react";
import { extendTo, inRange, limitedRange, rangeLength, type StepRange } from "../lib/range";
import { EVENT_LABEL, type StepEvent } from "../lib/stepEvents";

/** A mark drawn under the steps: its id, its steps (named as the API names them) and a label. */
export interface TimelineMark extends StepRange {
  id: number;
  label?: string;
}

/** What the lanes under the steps show, one value per step (any lane may be absent). */
export interface TimelineLanes {
  /** the action of each step: its number and name */
  actions?: { value: number; name: string }[];
  /** R_env of each step */
  rewards?: (number | null | undefined)[];
  /** task events (goal reached, crash) */
  events?: (StepEvent | null)[];
  /** the action names of the env, in order (for the legend) */
  actionNames?: string[];
}

export interface TimelineProps {
  length: number;
  maxLen: number;
  current: number;
  selection: StepRange | null;
  /** a new selection; `clamped` when the l limit shortened it */
  onSelect: (r: StepRange, clamped?: boolean) => void;
  onSeek: (step: number) => void;
  marks?: TimelineMark[];
  selectedMarkId?: number | null;
  onMarkClick?: (id: number) => void;
  highlights?: number[];
  /** λ·R_s per step under the R_s refitted from this iteration's feedback (after a submit) */
  shaping?: (number | null | undefined)[];
  /** λ·R_s per step under the R_s the iteration trained with (the one in force while marking) */
  shapingBefore?: (number | null | undefined)[];
  lanes?: TimelineLanes;
  /** a message about the l limit from the keyboard, shown as the mouse's own */
  limitNote?: string | null;
  disabled?: boolean;
}

export const limitMessage = (l: number) => `limited to ${l} steps (this run's l)`;

const ACTION_COLORS = ["#2563eb", "#f59e0b", "#10b981", "#8b5cf6", "#ec4899", "#14b8a6", "#64748b", "#ef4444"];
export const actionColor = (a: number) => ACTION_COLORS[((a % ACTION_COLORS.length) + ACTION_COLORS.length) % ACTION_COLORS.length];

function rewardColor(v: number | null | undefined, max: number): string {
  if (typeof v !== "number" || v === 0) return "rgba(148, 163, 184, 0.18)";
  const a = 0.15 + 0.8 * Math.min(1, Math.abs(v) / max);
  return v > 0 ? `rgba(22, 163, 74, ${a})` : `rgba(234, 88, 12, ${a})`;
}

type Drag = { anchor: number; kind: "new" | "resize" };

/**
 * The step timeline of one trajectory, edited like a video labeller: click to seek, drag to select
 * a range of at most `maxLen` steps, Shift-click to extend the range, drag its edges to resize it
 * (the l limit is applied the same way as for the keys, with the same message). Lanes show the
 * action, R_env, λ·R_s (under the R_s in force, and after a submit under the refitted one, on one colour
 * scale) and task events of every step; hovering a step
 * tells its details. Marks are drawn below; a click selects one.
 */
export function Timeline(props: TimelineProps) {
  const { length, maxLen, current, selection, onSelect, onSeek, marks = [], highlights = [], shaping, shapingBefore, lanes = {} } = props;
  const drag = useRef<Drag | null>(null);
  const [dragging, setDragging] = useState(false);
  const [clamped, setClamped] = useState(false);
  const [hover, setHover] = useState<number | null>(null);
  const hl = new Set(highlights);

  useEffect(() => {
    if (!dragging) return;
    const up = () => {
      drag.current = null;
      setDragging(false);
    };
    window.addEventListener("mouseup", up);
    return () => window.removeEventListener("mouseup", up);
  }, [dragging]);

  const startDrag = (d: Drag) => {
    drag.current = d;
    setDragging(true);
  };

  const down = (step: number, e: React.MouseEvent) => {
    if (e.button !== 0) return;
    e.preventDefault();
    if (props.disabled) {
      onSeek(step);
      return;
    }
    if (e.shiftKey && selection) {
      const r = extendTo(selection, step, maxLen, length);
      setClamped(r.clamped);
      onSelect(r.range, r.clamped);
      onSeek(step);
      return;
    }
    onSeek(step);
    setClamped(false);
    startDrag({ anchor: step, kind: "new" });
    onSelect({ start_step: step, end_step: step }, false);
  };
  const grabEdge = (edge: "start" | "end", e: React.MouseEvent) => {
    if (e.button !== 0 || !selection || props.disabled) return;
    e.preventDefault();
    e.stopPropagation();
    setClamped(false);
    startDrag({ anchor: edge === "start" ? selection.end_step : selection.start_step, kind: "resize" });
  };
  const over = (step: number) => {
    setHover(step);
    const d = drag.current;
    if (!d || props.disabled) return;
    const r = limitedRange(d.anchor, step, maxLen, length);
    setClamped(r.clamped);
    onSelect(r.range, r.clamped);
    onSeek(step < d.anchor ? r.range.start_step : r.range.end_step);
  };

  const cols = { gridTemplateColumns: `repeat(${length}, minmax(0, 1fr))` };
  // one scale for both lanes, so the change of a step's colour is the change of its penalty
  const maxShaping = Math.max(1e-9, ...[...(shaping ?? []), ...(shapingBefore ?? [])].map((v) => (typeof v === "number" ? Math.abs(v) : 0)));
  const hasShaping = !!shaping && shaping.some((v) => typeof v === "number");
  const hasBefore = !!shapingBefore && shapingBefore.some((v) => typeof v === "number");
  const maxReward = lanes.rewards ? Math.max(1e-9, ...lanes.rewards.map((v) => (typeof v === "number" ? Math.abs(v) : 0))) : 1;
  const hasEvents = !!lanes.events && lanes.events.some((e) => e);
  const cells = Array.from({ length }, (_, i) => i);
  const tickEvery = length > 60 ? 10 : length > 25 ? 5 : 1;
  const note = props.limitNote ?? (clamped ? limitMessage(maxLen) : null);

  const describe = (i: number): string => {
    const parts = [`step ${i}`];
    const a = lanes.actions?.[i];
    if (a) parts.push(`action ${a.name} (= ${a.value})`);
    const r = lanes.rewards?.[i];
    if (typeof r === "number") parts.push(`R_env ${r.toFixed(3)}`);
    const b = shapingBefore?.[i];
    const s = shaping?.[i];
    if (typeof b === "number" && typeof s === "number") parts.push(`λ·R_s ${b.toFixed(3)} → ${s.toFixed(3)} after the refit`);
    else if (typeof s === "number") parts.push(`λ·R_s ${s.toFixed(3)} after the refit`);
    else if (typeof b === "number") parts.push(`λ·R_s ${b.toFixed(3)}`);
    const ev = lanes.events?.[i];
    if (ev) parts.push(EVENT_LABEL[ev]);
    if (hl.has(i)) parts.push("rule matches");
    const m = marks.filter((x) => inRange(x, i));
    if (m.length) parts.push(`in ${m.length === 1 ? "a mark" : `${m.length} marks`}`);
    return parts.join(" · ");
  };

  const lane = (name: string, title: string, testid: string, body: React.ReactNode) => (
    <div className="tl-lane" title={title}>
      <span className="tl-lane-label">{name}</span>
      <div className="tl-lane-row" data-testid={testid} style={cols}>
        {body}
      </div>
    </div>
  );

  const shapingLane = (name: string, title: string, testid: string, values: (number | null | undefined)[]) =>
    lane(
      name,
      title,
      testid,
      cells.map((i) => {
        const v = values[i];
        const a = typeof v === "number" ? Math.min(1, Math.abs(v) / maxShaping) : 0;
        return (
          <div key={i} className="tl-shape" data-value={typeof v === "number" ? v : undefined} style={{ background: `rgba(220, 38, 38, ${0.08 + 0.8 * a})` }} onMouseOver={() => over(i)} onMouseDown={(e) => down(i, e)} />
        );
      }),
    );

  return (
    <div className="timeline" data-testid="timeline" aria-label="Step timeline" onMouseLeave={() => setHover(null)}>
      <div className="tl-lane">
        <span className="tl-lane-label">steps</span>
        <div className={"timeline-track" + (dragging ? " dragging" : "")} role="group" style={cols}>
          {cells.map((i) => {
            const cls = ["tl-cell"];
            const sel = inRange(selection, i);
            if (sel) cls.push("selected");
            if (i === current) cls.push("current");
            if (hl.has(i)) cls.push("match");
            if (marks.some((m) => inRange(m, i))) cls.push("marked");
            if (hover === i) cls.push("hover");
            return (
              <div key={i} data-step={i} className={cls.join(" ")} onMouseDown={(e) => down(i, e)} onMouseOver={() => over(i)}>
                {!props.disabled && selection && i === selection.start_step && (
                  <span className="tl-handle start" data-testid="tl-handle-start" title="Drag to move the start" onMouseDown={(e) => grabEdge("start", e)} />
                )}
                {!props.disabled && selection && i === selection.end_step && (
                  <span className="tl-handle end" data-testid="tl-handle-end" title="Drag to move the end" onMouseDown={(e) => grabEdge("end", e)} />
                )}
              </div>
            );
          })}
        </div>
      </div>
      {lanes.actions &&
        lane(
          "action",
          "The action of each step",
          "lane-action",
          cells.map((i) => {
            const a = lanes.actions![i];
            return <div key={i} className="tl-lane-cell" style={{ background: a ? actionColor(a.value) : undefined }} onMouseOver={() => over(i)} onMouseDown={(e) => down(i, e)} />;
          }),
        )}
      {lanes.rewards &&
        lane(
          "R_env",
          "The environment reward of each step (green: positive, orange: negative)",
          "lane-reward",
          cells.map((i) => (
            <div key={i} className="tl-lane-cell" style={{ background: rewardColor(lanes.rewards![i], maxReward) }} onMouseOver={() => over(i)} onMouseDown={(e) => down(i, e)} />
          )),
        )}
      {hasBefore &&
        shapingLane(
          hasShaping ? "λ·R_s before" : "λ·R_s",
          "Shaping penalty λ·R_s per step under the R_s this iteration trained with (darker = stronger penalty)",
          "shaping-before-strip",
          shapingBefore!,
        )}
      {hasShaping &&
        shapingLane(
          hasBefore ? "λ·R_s after" : "λ·R_s",
          "Shaping penalty λ·R_s per step under the R_s refitted from this iteration's marks (darker = stronger penalty)",
          "shaping-strip",
          shaping!,
        )}
      {hasEvents &&
        lane(
          "events",
          "Task events: goal reached, crash",
          "lane-events",
          cells.map((i) => {
            const ev = lanes.events![i];
            return (
              <div key={i} className={"tl-lane-cell tl-event" + (ev ? ` ev-${ev}` : "")} data-event={ev ?? undefined} onMouseOver={() => over(i)} onMouseDown={(e) => down(i, e)}>
                {ev === "goal" ? "★" : ev === "crash" ? "✕" : ""}
              </div>
            );
          }),
        )}
      {marks.length > 0 && (
        <div className="tl-lane">
          <span className="tl-lane-label">marks</span>
          <div className="timeline-marks" style={cols}>
            {marks.map((m) => (
              <button
                type="button"
                key={m.id}
                className={"tl-mark" + (props.selectedMarkId === m.id ? " active" : "")}
                style={{ gridColumn: `${m.start_step + 1} / ${m.end_step + 2}` }}
                title={`${m.label ?? `steps ${m.start_step}–${m.end_step}`}: click to select and edit`}
                aria-pressed={props.selectedMarkId === m.id}
                data-review-keys="true"
                onClick={() => props.onMarkClick?.(m.id)}
              >
                {m.label ?? `${m.start_step}–${m.end_step}`}
              </button>
            ))}
          </div>
        </div>
      )}
      <div className="tl-lane">
        <span className="tl-lane-label" />
        <div className="timeline-ticks" style={cols}>
          {cells.map((i) => (
            <span key={i}>{i % tickEvery === 0 ? i : ""}</span>
          ))}
        </div>
      </div>
      {lanes.actionNames && lanes.actionNames.length > 0 && lanes.actions && (
        <div className="tl-legend small muted" data-testid="action-legend">
          {lanes.actionNames.map((n, a) => (
            <span key={a} className="tl-legend-item">
              <i style={{ background: actionColor(a) }} /> {n} = {a}
            </span>
          ))}
        </div>
      )}
      <div className="timeline-hover mono small" data-testid="tl-hover" aria-hidden={hover === null}>
        {hover !== null ? describe(hover) : describe(current)}
      </div>
      <div className="timeline-status" aria-live="polite">
        {selection ? (
          <span data-testid="selection-label">
            Range {selection.start_step}–{selection.end_step} · {rangeLength(selection)} of at most {maxLen} steps
          </span>
        ) : props.disabled ? (
          <span className="muted">Click to jump to a step.{hasShaping || hasBefore ? " Red lane: shaping penalty λ·R_s per step (darker = stronger)." : ""}</span>
        ) : (
          <span className="muted">Drag on the timeline or press [ and ] to select up to {maxLen} steps; Shift-click extends, the edges resize.</span>
        )}
        {note && (
          <span className="hint warn" data-testid="limit-note">
            {" "}
            · {note}
          </span>
        )}
      </div>
    </div>
  );
}
