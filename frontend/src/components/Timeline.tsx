import { useEffect, useRef, useState } from "react";
import { dragRange, inRange, rangeLength, type Range } from "../lib/range";

export interface TimelineMark {
  id: number;
  start: number;
  end: number;
  label?: string;
}

export interface TimelineProps {
  length: number;
  maxLen: number;
  current: number;
  selection: Range | null;
  onSelect: (r: Range) => void;
  onSeek: (step: number) => void;
  marks?: TimelineMark[];
  selectedMarkId?: number | null;
  onMarkClick?: (id: number) => void;
  highlights?: number[];
  shaping?: (number | null | undefined)[];
  disabled?: boolean;
}

/**
 * The step timeline of one trajectory: click to seek, drag to select a range of at most `maxLen`
 * steps (the limit is applied while dragging), marks drawn below, rule matches highlighted,
 * and the per-step shaping penalty (when known) as a heat strip.
 */
export function Timeline(props: TimelineProps) {
  const { length, maxLen, current, selection, onSelect, onSeek, marks = [], highlights = [], shaping } = props;
  const anchor = useRef<number | null>(null);
  const [dragging, setDragging] = useState(false);
  const [clamped, setClamped] = useState(false);
  const hl = new Set(highlights);

  useEffect(() => {
    if (!dragging) return;
    const up = () => {
      anchor.current = null;
      setDragging(false);
    };
    window.addEventListener("mouseup", up);
    return () => window.removeEventListener("mouseup", up);
  }, [dragging]);

  const down = (step: number, e: React.MouseEvent) => {
    if (e.button !== 0) return;
    e.preventDefault();
    onSeek(step);
    if (props.disabled) return;
    anchor.current = step;
    setDragging(true);
    setClamped(false);
    onSelect({ start: step, end: step });
  };
  const over = (step: number) => {
    if (anchor.current === null || props.disabled) return;
    const r = dragRange(anchor.current, step, maxLen, length);
    setClamped(Math.abs(step - anchor.current) + 1 > maxLen);
    onSelect(r);
    onSeek(step < anchor.current ? r.start : r.end);
  };

  const maxShaping = shaping
    ? Math.max(1e-9, ...shaping.map((v) => (typeof v === "number" ? Math.abs(v) : 0)))
    : 1;
  const hasShaping = !!shaping && shaping.some((v) => typeof v === "number");
  const cells = Array.from({ length }, (_, i) => i);
  const tickEvery = length > 60 ? 10 : length > 25 ? 5 : 1;

  return (
    <div className="timeline" data-testid="timeline" aria-label="Step timeline">
      <div
        className={"timeline-track" + (dragging ? " dragging" : "")}
        role="group"
        style={{ gridTemplateColumns: `repeat(${length}, minmax(0, 1fr))` }}
      >
        {cells.map((i) => {
          const cls = ["tl-cell"];
          if (inRange(selection, i)) cls.push("selected");
          if (i === current) cls.push("current");
          if (hl.has(i)) cls.push("match");
          if (marks.some((m) => i >= m.start && i <= m.end)) cls.push("marked");
          return (
            <div
              key={i}
              data-step={i}
              className={cls.join(" ")}
              title={`step ${i}`}
              onMouseDown={(e) => down(i, e)}
              onMouseOver={() => over(i)}
            />
          );
        })}
      </div>
      {marks.length > 0 && (
        <div className="timeline-marks" style={{ gridTemplateColumns: `repeat(${length}, minmax(0, 1fr))` }}>
          {marks.map((m) => (
            <button
              type="button"
              key={m.id}
              className={"tl-mark" + (props.selectedMarkId === m.id ? " active" : "")}
              style={{ gridColumn: `${m.start + 1} / ${m.end + 2}` }}
              title={m.label ?? `steps ${m.start}–${m.end}`}
              onClick={() => props.onMarkClick?.(m.id)}
            >
              {m.label ?? `${m.start}–${m.end}`}
            </button>
          ))}
        </div>
      )}
      {hasShaping && (
        <div
          className="timeline-shaping"
          data-testid="shaping-strip"
          style={{ gridTemplateColumns: `repeat(${length}, minmax(0, 1fr))` }}
          title="Shaping penalty λ·R_s per step (darker = stronger penalty)"
        >
          {cells.map((i) => {
            const v = shaping![i];
            const a = typeof v === "number" ? Math.min(1, Math.abs(v) / maxShaping) : 0;
            return (
              <div
                key={i}
                className="tl-shape"
                style={{ background: `rgba(220, 38, 38, ${0.08 + 0.8 * a})` }}
                title={typeof v === "number" ? `step ${i}: shaping ${v.toFixed(3)}` : `step ${i}`}
              />
            );
          })}
        </div>
      )}
      <div className="timeline-ticks" style={{ gridTemplateColumns: `repeat(${length}, minmax(0, 1fr))` }}>
        {cells.map((i) => (
          <span key={i}>{i % tickEvery === 0 ? i : ""}</span>
        ))}
      </div>
      <div className="timeline-status" aria-live="polite">
        {selection ? (
          <span data-testid="selection-label">
            Range {selection.start}–{selection.end} · {rangeLength(selection)} of at most {maxLen} steps
          </span>
        ) : props.disabled ? (
          <span className="muted">
            Click to jump to a step.{hasShaping ? " Red strip: shaping penalty λ·R_s per step (darker = stronger)." : ""}
          </span>
        ) : (
          <span className="muted">Drag on the timeline or press [ and ] to select up to {maxLen} steps.</span>
        )}
        {clamped && dragging && <span className="hint warn"> · limited to {maxLen} steps</span>}
      </div>
    </div>
  );
}
