import { act, fireEvent, render, renderHook, screen, waitFor } from "@testing-library/react";
import { beforeEach, describe, expect, it, vi } from "vitest";
import type { Mark, MarkPatch, NewMark } from "../api/types";

const db = vi.hoisted(() => ({ marks: [] as Mark[], next: 1 }));
vi.mock("../api/client", () => ({
  api: {
    listMarks: vi.fn(async () => [...db.marks]),
    addMark: vi.fn(async (_r: number, _i: number, m: NewMark) => {
      const mark = { id: db.next++, iteration: 1, trajectory_rank: 0, author: null, created_at: "", updated_at: "", status: "pending", reason: null, ...m } as Mark;
      db.marks.push(mark);
      return mark;
    }),
    updateMark: vi.fn(async (_r: number, _i: number, id: number, p: MarkPatch) => {
      const i = db.marks.findIndex((m) => m.id === id);
      db.marks[i] = { ...db.marks[i], ...p } as Mark;
      return db.marks[i];
    }),
    deleteMark: vi.fn(async (_r: number, _i: number, id: number) => {
      db.marks = db.marks.filter((m) => m.id !== id);
      return null;
    }),
  },
}));

import { api } from "../api/client";
import { MarkList } from "../components/MarkList";
import { useMarkDraft } from "../lib/useMarkDraft";
import { useMarks } from "../lib/useMarks";
import { useReviewKeys, type ReviewKeyHandlers } from "../lib/useReviewKeys";
import { useTrajectoryPlayback } from "../lib/useTrajectoryPlayback";
import { stepEvents } from "../lib/stepEvents";
import { makeMark, makeTrajectory } from "./fixtures";

const body = (start: number, end: number) => ({ trajectory_id: 101, start_step: start, end_step: end, explanation: { kind: "action" as const } });

describe("useMarks", () => {
  beforeEach(() => {
    db.marks = [];
    db.next = 1;
    vi.clearAllMocks();
  });

  it("undoes and redoes add, edit and remove through the API, following a re-added mark's new id", async () => {
    const { result } = renderHook(() => useMarks(7, 1));
    await waitFor(() => expect(result.current.loading).toBe(false));
    await act(async () => void (await result.current.add(body(0, 1))));
    await act(async () => void (await result.current.update(1, { start_step: 2, end_step: 3 })));
    await act(async () => void (await result.current.remove(1)));
    expect(result.current.marks).toEqual([]);
    expect(result.current.undoLabel).toBe("remove");

    await act(async () => void (await result.current.undo())); // the removed mark comes back as mark 2
    expect(result.current.marks.map((m) => [m.id, m.start_step, m.end_step])).toEqual([[2, 2, 3]]);
    await act(async () => void (await result.current.undo())); // the edit is undone on mark 2
    expect(api.updateMark).toHaveBeenLastCalledWith(7, 1, 2, body(0, 1));
    expect(result.current.marks.map((m) => [m.id, m.start_step, m.end_step])).toEqual([[2, 0, 1]]);
    await act(async () => void (await result.current.undo())); // the add is undone: mark 2 removed
    expect(api.deleteMark).toHaveBeenLastCalledWith(7, 1, 2);
    expect(result.current.marks).toEqual([]);
    expect(result.current.canUndo).toBe(false);

    await act(async () => void (await result.current.redo()));
    await act(async () => void (await result.current.redo()));
    expect(result.current.marks.map((m) => [m.id, m.start_step, m.end_step])).toEqual([[3, 2, 3]]);
    // a new edit clears what could be redone
    await act(async () => void (await result.current.add(body(5, 5))));
    expect(result.current.canRedo).toBe(false);
    act(() => result.current.clearHistory());
    expect(result.current.canUndo).toBe(false);
  });
});

describe("useMarkDraft", () => {
  beforeEach(() => sessionStorage.clear());

  it("edits a selected mark on a copy and starts the next mark with no features or rule", () => {
    const { result } = renderHook(() => useMarkDraft(7, 1, ["feature", "action", "rule"]));
    act(() => result.current.setDraft({ kind: "feature", features: ["orient"], rule: "" }));
    act(() => result.current.setSelection(101, { start_step: 1, end_step: 2 }));
    act(() => result.current.edit(makeMark(4, { trajectory_id: 102, start_step: 3, end_step: 5, explanation: { kind: "rule", rule: "COUNT(action == 1) > 1" } })));
    expect(result.current.editingId).toBe(4);
    expect(result.current.draft).toMatchObject({ kind: "rule", rule: "COUNT(action == 1) > 1" });
    expect(result.current.selectionOf(102)).toEqual({ start_step: 3, end_step: 5 });
    act(() => result.current.stopEdit());
    expect(result.current.draft).toEqual({ kind: "feature", features: ["orient"], rule: "" });
    act(() => result.current.saved(101));
    expect(result.current.draft).toEqual({ kind: "feature", features: [], rule: "" });
    expect(result.current.selectionOf(101)).toBeNull();
  });
});

describe("useTrajectoryPlayback", () => {
  it("plays to the last step and stops; seeks and steps stay inside the trajectory", () => {
    vi.useFakeTimers();
    try {
      const { result } = renderHook(() => useTrajectoryPlayback(4, 100));
      act(() => result.current.toggle());
      expect(result.current.playing).toBe(true);
      act(() => void vi.advanceTimersByTime(1000));
      expect(result.current.current).toBe(3);
      expect(result.current.playing).toBe(false);
      act(() => result.current.step(5));
      expect(result.current.current).toBe(3);
      act(() => result.current.seek(-2));
      expect(result.current.current).toBe(0);
      act(() => result.current.setSpeed(4));
      act(() => result.current.toggle());
      act(() => void vi.advanceTimersByTime(25));
      expect(result.current.current).toBe(1);
    } finally {
      vi.useRealTimers();
    }
  });
});

function Keys(h: Partial<ReviewKeyHandlers>) {
  const noop = () => {};
  useReviewKeys({ togglePlay: noop, step: noop, setStartStep: noop, setEndStep: noop, addMark: noop, removeMark: noop, ...h });
  return (
    <div>
      <input aria-label="Rule" />
      <button type="button" data-review-keys="true">
        traj
      </button>
      <button type="button">plain</button>
      <input type="checkbox" aria-label="feature" />
    </div>
  );
}

describe("useReviewKeys", () => {
  it("works whatever has focus: Enter in the rule box adds, typing keys stay in the field", () => {
    const h = { addMark: vi.fn(), setStartStep: vi.fn(), step: vi.fn(), seek: vi.fn(), undo: vi.fn(), redo: vi.fn(), togglePlay: vi.fn() };
    render(<Keys {...h} />);
    const rule = screen.getByLabelText("Rule");
    fireEvent.keyDown(rule, { key: "[" });
    fireEvent.keyDown(rule, { key: "ArrowLeft" });
    fireEvent.keyDown(rule, { key: "z", ctrlKey: true });
    expect(h.setStartStep).not.toHaveBeenCalled();
    expect(h.step).not.toHaveBeenCalled();
    expect(h.undo).not.toHaveBeenCalled();
    fireEvent.keyDown(rule, { key: "Enter" });
    expect(h.addMark).toHaveBeenCalledTimes(1);
    // a trajectory button: Enter adds the mark, space plays
    const traj = screen.getByText("traj");
    fireEvent.keyDown(traj, { key: "Enter" });
    fireEvent.keyDown(traj, { key: " " });
    expect(h.addMark).toHaveBeenCalledTimes(2);
    expect(h.togglePlay).toHaveBeenCalledTimes(1);
    // an ordinary button keeps Enter and space
    fireEvent.keyDown(screen.getByText("plain"), { key: "Enter" });
    expect(h.addMark).toHaveBeenCalledTimes(2);
    // a checkbox keeps space, passes the arrows and brackets on
    const box = screen.getByLabelText("feature");
    fireEvent.keyDown(box, { key: "ArrowRight" });
    fireEvent.keyDown(box, { key: "[" });
    expect(h.step).toHaveBeenCalledWith(1);
    expect(h.setStartStep).toHaveBeenCalledTimes(1);
    fireEvent.keyDown(window, { key: "Home" });
    fireEvent.keyDown(window, { key: "End" });
    expect(h.seek.mock.calls).toEqual([["first"], ["last"]]);
    fireEvent.keyDown(window, { key: "z", ctrlKey: true });
    fireEvent.keyDown(window, { key: "y", ctrlKey: true });
    fireEvent.keyDown(window, { key: "Z", metaKey: true, shiftKey: true });
    expect(h.undo).toHaveBeenCalledTimes(1);
    expect(h.redo).toHaveBeenCalledTimes(2);
  });
});

describe("MarkList", () => {
  it("numbers the marks, names the trajectory, and a click selects (never copies)", () => {
    const onSelect = vi.fn();
    const onRemove = vi.fn();
    const marks = [makeMark(3, { trajectory_id: 102, start_step: 1, end_step: 2, explanation: { kind: "action" } })];
    render(<MarkList marks={marks} trajectories={[makeTrajectory(101, 0, 5), makeTrajectory(102, 1, 5)]} selectedId={3} editable onSelect={onSelect} onRemove={onRemove} />);
    const item = screen.getByText("Mark 1 · trajectory #2 · steps 1–2");
    fireEvent.click(item);
    expect(onSelect).toHaveBeenCalledWith(marks[0]);
    expect(item.closest("button")).toHaveAttribute("aria-pressed", "true");
    fireEvent.click(screen.getByRole("button", { name: "Remove mark 1–2" }));
    expect(onRemove).toHaveBeenCalledWith(marks[0]);
  });
});

describe("stepEvents", () => {
  it("finds goal reached and crash from the frames after each action", () => {
    const t = makeTrajectory(1, 0, 3);
    t.steps.forEach((s, i) => (s.frame = { agent: [i, 0], goal: [3, 0] }));
    t.final = { features: null, frame: { agent: [3, 0], goal: [3, 0] } };
    expect(stepEvents(t)).toEqual([null, null, "goal"]);
    t.steps.forEach((s) => (s.frame = { crashed: false }));
    t.steps[2].frame = { crashed: true };
    t.final = { features: null, frame: { crashed: true } };
    expect(stepEvents(t)).toEqual([null, "crash", null]);
  });
});
