import { fireEvent, render, screen } from "@testing-library/react";
import { useState } from "react";
import { describe, expect, it, vi } from "vitest";
import { Timeline } from "../components/Timeline";
import { dragRange, extendTo, withEnd, withEndL, withStart, withStartL, type StepRange } from "../lib/range";

function Harness({ length = 20, maxLen = 5, onSelect }: { length?: number; maxLen?: number; onSelect?: (r: StepRange) => void }) {
  const [sel, setSel] = useState<StepRange | null>(null);
  const [cur, setCur] = useState(0);
  return (
    <Timeline
      length={length}
      maxLen={maxLen}
      current={cur}
      selection={sel}
      onSelect={(r) => {
        onSelect?.(r);
        setSel(r);
      }}
      onSeek={setCur}
    />
  );
}

const cell = (i: number) => document.querySelector(`[data-step="${i}"]`) as HTMLElement;
const selected = () => Array.from(document.querySelectorAll(".tl-cell.selected")).map((e) => Number((e as HTMLElement).dataset.step));

describe("range rules", () => {
  it("clamps a drag to at most l steps towards the pointer", () => {
    expect(dragRange(3, 12, 5, 20)).toEqual({ start_step: 3, end_step: 7 });
    expect(dragRange(10, 0, 5, 20)).toEqual({ start_step: 6, end_step: 10 });
    expect(dragRange(2, 4, 5, 20)).toEqual({ start_step: 2, end_step: 4 });
    expect(dragRange(18, 40, 5, 20)).toEqual({ start_step: 18, end_step: 19 });
  });
  it("[ and ] move one edge, keep the other, stop l steps away and say so", () => {
    expect(withStart(null, 4, 5, 20)).toEqual({ start_step: 4, end_step: 4 });
    expect(withEnd({ start_step: 4, end_step: 4 }, 6, 5, 20)).toEqual({ start_step: 4, end_step: 6 });
    // end too far: the end stops l steps from the start (as a drag does), flagged as clamped
    expect(withEndL({ start_step: 4, end_step: 6 }, 12, 5, 20)).toEqual({ range: { start_step: 4, end_step: 8 }, clamped: true });
    // start moved back too far: the start stops l steps before the end
    expect(withStartL({ start_step: 8, end_step: 12 }, 2, 5, 20)).toEqual({ range: { start_step: 8, end_step: 12 }, clamped: true });
    expect(withStartL({ start_step: 8, end_step: 12 }, 6, 5, 20)).toEqual({ range: { start_step: 8, end_step: 12 }, clamped: true });
    expect(withStartL({ start_step: 8, end_step: 12 }, 9, 5, 20)).toEqual({ range: { start_step: 9, end_step: 12 }, clamped: false });
    // ] before [ (the end left of the start): the old start becomes the end, nothing collapses
    expect(withEnd({ start_step: 9, end_step: 11 }, 7, 5, 20)).toEqual({ start_step: 7, end_step: 9 });
    // [ after the end: the old end becomes the start
    expect(withStart({ start_step: 4, end_step: 6 }, 9, 5, 20)).toEqual({ start_step: 6, end_step: 9 });
  });
  it("Shift-click extends from the farther edge, within l", () => {
    expect(extendTo({ start_step: 4, end_step: 5 }, 7, 5, 20)).toEqual({ range: { start_step: 4, end_step: 7 }, clamped: false });
    expect(extendTo({ start_step: 4, end_step: 5 }, 1, 5, 20)).toEqual({ range: { start_step: 1, end_step: 5 }, clamped: false });
    expect(extendTo({ start_step: 4, end_step: 5 }, 12, 5, 20)).toEqual({ range: { start_step: 4, end_step: 8 }, clamped: true });
  });
});

describe("Timeline drag selection", () => {
  it("selects the dragged range", () => {
    render(<Harness />);
    fireEvent.mouseDown(cell(2), { button: 0 });
    fireEvent.mouseOver(cell(3));
    fireEvent.mouseOver(cell(5));
    fireEvent.mouseUp(window);
    expect(selected()).toEqual([2, 3, 4, 5]);
    expect(screen.getByTestId("selection-label")).toHaveTextContent("Range 2–5 · 4 of at most 5 steps");
  });

  it("never selects more than l steps while dragging, in both directions", () => {
    const seen: StepRange[] = [];
    render(<Harness maxLen={4} onSelect={(r) => seen.push(r)} />);
    fireEvent.mouseDown(cell(10), { button: 0 });
    for (let i = 11; i <= 19; i++) fireEvent.mouseOver(cell(i));
    // during the drag, the limit is shown and no intermediate selection is longer than l
    expect(screen.getByText(/limited to 4 steps/)).toBeInTheDocument();
    expect(selected()).toEqual([10, 11, 12, 13]);
    for (let i = 9; i >= 0; i--) fireEvent.mouseOver(cell(i));
    expect(selected()).toEqual([7, 8, 9, 10]);
    fireEvent.mouseUp(window);
    expect(seen.length).toBeGreaterThan(10);
    expect(Math.max(...seen.map((r) => r.end_step - r.start_step + 1))).toBeLessThanOrEqual(4);
    // after mouseup, hovering no longer changes the selection
    fireEvent.mouseOver(cell(15));
    expect(selected()).toEqual([7, 8, 9, 10]);
  });

  it("does not select when disabled (iteration submitted) but still seeks", () => {
    const onSelect = vi.fn();
    const onSeek = vi.fn();
    render(<Timeline length={10} maxLen={3} current={0} selection={null} onSelect={onSelect} onSeek={onSeek} disabled />);
    fireEvent.mouseDown(cell(4), { button: 0 });
    fireEvent.mouseOver(cell(5));
    expect(onSelect).not.toHaveBeenCalled();
    expect(onSeek).toHaveBeenCalledWith(4);
  });

  it("draws the shaping penalty strip and rule matches", () => {
    render(
      <Timeline length={6} maxLen={3} current={0} selection={null} onSelect={() => {}} onSeek={() => {}} highlights={[1, 2]} shaping={[0, -0.5, -1, 0, null, 0]} />,
    );
    expect(screen.getByTestId("shaping-strip").children).toHaveLength(6);
    expect(Array.from(document.querySelectorAll(".tl-cell.match")).map((e) => (e as HTMLElement).dataset.step)).toEqual(["1", "2"]);
  });
});

describe("Timeline lanes", () => {
  it("draws the action, reward and event lanes with a legend of action numbers", () => {
    render(
      <Timeline
        length={4}
        maxLen={3}
        current={0}
        selection={null}
        onSelect={() => {}}
        onSeek={() => {}}
        lanes={{
          actions: [0, 1, 1, 0].map((a) => ({ value: a, name: a ? "turn" : "forward" })),
          rewards: [-1, 0, 0, 1],
          events: [null, null, null, "goal"],
          actionNames: ["forward", "turn"],
        }}
      />,
    );
    expect(screen.getByTestId("lane-action").children).toHaveLength(4);
    expect(screen.getByTestId("lane-reward").children).toHaveLength(4);
    expect(screen.getByTestId("lane-events").querySelector("[data-event=goal]")).not.toBeNull();
    expect(screen.getByTestId("action-legend")).toHaveTextContent("forward = 0");
    expect(screen.getByTestId("action-legend")).toHaveTextContent("turn = 1");
    expect(screen.queryByTestId("shaping-strip")).toBeNull(); // no R_s in this iteration: no lane
    fireEvent.mouseOver(screen.getByTestId("lane-events").children[3]);
    expect(screen.getByTestId("tl-hover")).toHaveTextContent("step 3 · action forward (= 0) · R_env 1.000 · goal reached");
  });
});
