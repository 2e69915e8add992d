import { act, cleanup, fireEvent, render, screen, waitFor } from "@testing-library/react";
import userEvent from "@testing-library/user-event";
import { beforeEach, describe, expect, it, vi } from "vitest";
import type { Mark, NewMark } from "../api/types";
import { ApiError } from "../api/errors";
import { gridEnv, iteration, makeMark, makeTrajectory, run } from "./fixtures";

const state = vi.hoisted(() => ({ marks: [] as Mark[], nextId: 1, failNextAdd: false }));

vi.mock("../api/client", () => ({
  api: {
    getRun: vi.fn(async () => run),
    getIteration: vi.fn(async () => iteration),
    listTrajectories: vi.fn(async () => [makeTrajectory(101, 0, 20), makeTrajectory(102, 1, 12)]),
    listMarks: vi.fn(async () => [...state.marks]),
    addMark: vi.fn(async (_r: number, _i: number, m: NewMark) => {
      if (state.failNextAdd) {
        state.failNextAdd = false;
        throw new ApiError(409, "This iteration is no longer waiting for feedback.");
      }
      const mark = makeMark(state.nextId++, m);
      state.marks.push(mark);
      return mark;
    }),
    updateMark: vi.fn(),
    deleteMark: vi.fn(async (_r: number, _i: number, id: number) => {
      state.marks = state.marks.filter((m) => m.id !== id);
      return null;
    }),
    submit: vi.fn(async () => ({})),
    stopRun: vi.fn(async () => ({ ...run, status: "stopped" })),
    resumeRun: vi.fn(async () => run),
    validateRule: vi.fn(async () => ({ valid: true, matching_steps: [1, 2] })),
    eventsUrl: () => "/events",
    // an event stream that never sends anything (the page polls)
    openEvents: () => Object.assign(new EventTarget(), { readyState: 0, CLOSED: 2, close: () => {} }),
  },
}));

import { api } from "../api/client";
import { ReviewPage } from "../pages/ReviewPage";

const key = (k: string) => fireEvent.keyDown(window, { key: k });
const selected = () => Array.from(document.querySelectorAll(".tl-cell.selected")).map((e) => Number((e as HTMLElement).dataset.step));

async function renderPage() {
  render(<ReviewPage runId={7} iteration={1} envs={[gridEnv]} />);
  await screen.findByTestId("player");
  await act(async () => {}); // flush the effects of the last commit (keyboard listener)
}

describe("ReviewPage marking", () => {
  beforeEach(() => {
    state.marks = [];
    state.nextId = 1;
    vi.mocked(api.addMark).mockClear();
  });

  it("sets a range with ← → [ ] (at most l) and adds it with Enter", async () => {
    const user = userEvent.setup({ delay: null });
    await renderPage();
    await user.click(screen.getByLabelText("orient"));
    (document.activeElement as HTMLElement).blur();
    key("ArrowRight");
    key("ArrowRight");
    expect(screen.getByTestId("step-counter")).toHaveTextContent("step 2 / 19");
    key("[");
    for (let i = 0; i < 8; i++) key("ArrowRight");
    key("]"); // step 10: range would be 9 long, l = 5 → the end stops at 6, as a drag does, and says so
    expect(selected()).toEqual([2, 3, 4, 5, 6]);
    expect(screen.getByTestId("limit-note")).toHaveTextContent("limited to 5 steps");
    for (let i = 0; i < 3; i++) key("ArrowLeft"); // step 7
    key("End");
    expect(screen.getByTestId("step-counter")).toHaveTextContent("step 19 / 19");
    key("Home");
    expect(screen.getByTestId("step-counter")).toHaveTextContent("step 0 / 19");
    key("Escape"); // clears the range
    expect(selected()).toEqual([]);
    for (let i = 0; i < 10; i++) key("ArrowRight");
    key("]"); // ] before [: a range ending at 10
    key("ArrowLeft");
    key("ArrowLeft");
    key("ArrowLeft");
    key("["); // start 7, end kept at 10
    expect(selected()).toEqual([7, 8, 9, 10]);
    key("Enter");
    await waitFor(() => expect(api.addMark).toHaveBeenCalledTimes(1));
    expect(vi.mocked(api.addMark).mock.calls[0][2]).toEqual({
      trajectory_id: 101,
      start_step: 7,
      end_step: 10,
      explanation: { kind: "feature", features: ["orient"] },
    });
    await waitFor(() => expect(screen.getByTestId("marks")).toHaveTextContent("steps 7–10"));
    // the next mark starts afresh: no range, no feature ticked
    expect(selected()).toEqual([]);
    expect(screen.getByLabelText("orient")).not.toBeChecked();
    // a click in the list selects the mark (shown on the timeline, edited in place), it adds nothing
    await user.click(screen.getByText(/Mark 1 · trajectory #1 · steps 7–10/));
    expect(selected()).toEqual([7, 8, 9, 10]);
    expect(screen.getByRole("heading", { name: "Edit mark 1" })).toBeInTheDocument();
    expect(screen.getByLabelText("orient")).toBeChecked();
    expect(api.addMark).toHaveBeenCalledTimes(1);
    // Delete removes the selected mark (focus still on the list button)
    key("Delete");
    await waitFor(() => expect(api.deleteMark).toHaveBeenCalledWith(7, 1, 1));
    await waitFor(() => expect(screen.getByTestId("marks")).not.toHaveTextContent("steps 7–10"));
    // Ctrl+Z brings it back (a new mark with the same range and explanation), Ctrl+Shift+Z removes it again
    fireEvent.keyDown(window, { key: "z", ctrlKey: true });
    await waitFor(() => expect(api.addMark).toHaveBeenCalledTimes(2));
    expect(vi.mocked(api.addMark).mock.calls[1][2]).toEqual(vi.mocked(api.addMark).mock.calls[0][2]);
    await waitFor(() => expect(screen.getByTestId("marks")).toHaveTextContent("steps 7–10"));
    fireEvent.keyDown(window, { key: "Z", ctrlKey: true, shiftKey: true });
    await waitFor(() => expect(api.deleteMark).toHaveBeenCalledWith(7, 1, 2));
    await waitFor(() => expect(screen.getByTestId("marks")).not.toHaveTextContent("steps 7–10"));
  });

  it("keeps the range and explanation when the API refuses a mark", async () => {
    const user = userEvent.setup({ delay: null });
    await renderPage();
    await user.click(screen.getByLabelText("A rule"));
    await user.type(screen.getByLabelText("Rule"), "COUNT(action = 1) > 1");
    await screen.findByTestId("rule-valid");
    // matching steps from the validation are highlighted on the timeline
    expect(Array.from(document.querySelectorAll(".tl-cell.match")).map((e) => (e as HTMLElement).dataset.step)).toEqual(["1", "2"]);
    const cells = document.querySelectorAll(".tl-cell");
    fireEvent.mouseDown(cells[3], { button: 0 });
    fireEvent.mouseOver(cells[4]);
    fireEvent.mouseOver(cells[12]);
    fireEvent.mouseUp(window);
    expect(selected()).toEqual([3, 4, 5, 6, 7]);
    state.failNextAdd = true;
    await user.click(screen.getByTestId("add-mark"));
    expect(await screen.findByText(/no longer waiting for feedback/)).toBeInTheDocument();
    expect(selected()).toEqual([3, 4, 5, 6, 7]);
    expect(screen.getByLabelText("Rule")).toHaveValue("COUNT(action = 1) > 1");
    await user.click(screen.getByTestId("add-mark"));
    await waitFor(() => expect(state.marks).toHaveLength(1));
    expect(state.marks[0]).toMatchObject({ start_step: 3, end_step: 7, explanation: { kind: "rule", rule: "COUNT(action = 1) > 1" } });
  });

  it("submits with zero marks", async () => {
    await renderPage();
    const reads = vi.mocked(api.getIteration).mock.calls.length;
    await act(async () => {
      fireEvent.click(screen.getByTestId("submit"));
    });
    expect(api.submit).toHaveBeenCalledWith(7, 1);
    // the page stays to show the refit; it reads the iteration again
    expect(window.location.hash).not.toBe("#/runs/7");
    expect(vi.mocked(api.getIteration).mock.calls.length).toBeGreaterThan(reads);
    expect(screen.getByText("Submitted: R_s is being refitted from your marks.")).toBeInTheDocument();
  });

  it("the current iteration shows λ·R_s in force per step and the shaped return", async () => {
    const t = makeTrajectory(101, 0, 6);
    t.steps.forEach((st, i) => (st.shaping_before = i === 2 ? -0.5 : -0.1));
    vi.mocked(api.listTrajectories).mockResolvedValue([t]);
    try {
      await renderPage();
      expect(screen.getByTestId("shaping-before-strip").children).toHaveLength(6);
      expect(screen.queryByTestId("shaping-strip")).toBeNull();
      // R_env −3 (every other step −1), λ·Σ R_s −1.0
      expect(screen.getByTestId("shaped-return")).toHaveTextContent("R_env −3.00 · λ·Σ R_s −1.000 · shaped return −4.000");
      key("ArrowRight");
      key("ArrowRight");
      expect(screen.getByTestId("shaping-before-value")).toHaveTextContent("-0.500");
      expect(screen.getByTestId("submit")).toBeEnabled();
    } finally {
      vi.mocked(api.listTrajectories).mockResolvedValue([makeTrajectory(101, 0, 20), makeTrajectory(102, 1, 12)]);
    }
  });

  it("after the refit: both λ·R_s lanes, the change per mark and what the feedback did", async () => {
    const t = makeTrajectory(101, 0, 6);
    t.steps.forEach((st, i) => {
      st.shaping_before = -0.1;
      st.shaping = i >= 2 && i <= 3 ? -0.9 : -0.1;
    });
    state.marks = [makeMark(5, { trajectory_id: 101, start_step: 2, end_step: 3, explanation: { kind: "action" } })];
    const feedback = {
      mark_effects: [{ mark_id: 5, rank: 0, start: 2, end: 3, steps: 2, before: -0.2, after: -1.8, change: -1.6 }],
      effect: { marked_steps: 2, unmarked_steps: 4, marked_before: -0.1, marked_after: -0.9, unmarked_before: -0.1, unmarked_after: -0.1, shaped_return_before: -3.6, shaped_return_after: -5.2 },
    };
    vi.mocked(api.getIteration).mockResolvedValue({ ...iteration, status: "done", submitted_at: iteration.created_at, metrics: { feedback } });
    vi.mocked(api.listTrajectories).mockResolvedValue([t]);
    try {
      await renderPage();
      expect(screen.getByTestId("shaping-before-strip").children).toHaveLength(6);
      expect(screen.getByTestId("shaping-strip").children).toHaveLength(6);
      expect(screen.getByTestId("mark-effect")).toHaveTextContent("λ·R_s on these 2 steps: −0.200 → −1.800 (−1.600)");
      expect(screen.getByTestId("effect-marked")).toHaveTextContent("marked steps (2): −0.100 → −0.900 (−0.800)");
      expect(screen.getByTestId("effect-unmarked")).toHaveTextContent("unmarked steps: −0.100 → −0.100 (±0.000)");
      expect(screen.getByTestId("shaped-return-after")).toHaveTextContent("λ·Σ R_s −2.200");
    } finally {
      state.marks = [];
      vi.mocked(api.getIteration).mockResolvedValue(iteration);
      vi.mocked(api.listTrajectories).mockResolvedValue([makeTrajectory(101, 0, 20), makeTrajectory(102, 1, 12)]);
    }
  });

  it("a submitted iteration is read-only and shows the shaping penalty per step", async () => {
    const t = makeTrajectory(101, 0, 10);
    t.steps.forEach((st, i) => (st.shaping = -0.1 * i));
    vi.mocked(api.getIteration).mockResolvedValue({ ...iteration, status: "done" });
    vi.mocked(api.listTrajectories).mockResolvedValue([t]);
    try {
      await renderPage();
      expect(screen.getByTestId("add-mark")).toBeDisabled();
      expect(screen.getByTestId("read-only-reason")).toHaveTextContent("Iteration 1 is done; its marks can no longer change.");
      expect(screen.queryByTestId("submit")).toBeNull();
      expect(screen.getByTestId("shaping-strip").children).toHaveLength(10);
      key("ArrowRight");
      key("ArrowRight");
      expect(screen.getByTestId("shaping-value")).toHaveTextContent("-0.200");
      // keys that would change marks do nothing
      key("[");
      expect(document.querySelectorAll(".tl-cell.selected")).toHaveLength(0);
    } finally {
      vi.mocked(api.getIteration).mockResolvedValue(iteration);
      vi.mocked(api.listTrajectories).mockResolvedValue([makeTrajectory(101, 0, 20), makeTrajectory(102, 1, 12)]);
    }
  });

  it("keeps the explanation being typed across a reload of the page", async () => {
    const user = userEvent.setup({ delay: null });
    await renderPage();
    await user.click(screen.getByLabelText("A rule"));
    await user.type(screen.getByLabelText("Rule"), "COUNT(action = 1) > 4");
    cleanup();
    await renderPage();
    expect(screen.getByLabelText("Rule")).toHaveValue("COUNT(action = 1) > 4");
  });

  it("edits a mark in place with PATCH", async () => {
    const user = userEvent.setup({ delay: null });
    state.marks = [makeMark(9, { trajectory_id: 101, start_step: 2, end_step: 4, explanation: { kind: "action" } })];
    vi.mocked(api.updateMark).mockImplementation(async (_r, _i, id, patch) => {
      const m = { ...state.marks.find((x) => x.id === id)!, ...patch } as Mark;
      state.marks = [m];
      return m;
    });
    await renderPage();
    await user.click(await screen.findByRole("button", { name: "Edit" }));
    expect(selected()).toEqual([2, 3, 4]);
    expect(screen.getByLabelText("The actions")).toBeChecked();
    await user.click(screen.getByLabelText("A feature"));
    await user.click(screen.getByLabelText("agent_x"));
    (document.activeElement as HTMLElement).blur();
    key("ArrowRight");
    key("]"); // current step 3 → range 2–3
    await user.click(screen.getByRole("button", { name: "Update mark" }));
    await waitFor(() => expect(api.updateMark).toHaveBeenCalledWith(7, 1, 9, { start_step: 2, end_step: 3, explanation: { kind: "feature", features: ["agent_x"] } }));
    expect(api.addMark).not.toHaveBeenCalled();
    await waitFor(() => expect(screen.getByTestId("marks")).toHaveTextContent("steps 2–3"));
  });
});

describe("ReviewPage rejected marks", () => {
  it("shows why the worker could not use a mark", async () => {
    state.marks = [
      { ...makeMark(5, { trajectory_id: 101, start_step: 0, end_step: 3, explanation: { kind: "rule", rule: "COUNT(action = 0) > 3" } }),
        status: "rejected", reason: "the marked steps do not satisfy their rule" },
      makeMark(6, { trajectory_id: 101, start_step: 4, end_step: 6, explanation: { kind: "action" } }),
    ];
    await renderPage();
    const notes = await screen.findAllByTestId("mark-rejected");
    expect(notes).toHaveLength(1);
    expect(notes[0]).toHaveTextContent("Not used: the marked steps do not satisfy their rule");
  });
});

describe("ReviewPage state and editing", () => {
  beforeEach(() => {
    state.marks = [];
    state.nextId = 1;
    vi.mocked(api.addMark).mockClear();
    vi.mocked(api.updateMark).mockReset();
  });

  it("a stopped run's review is read-only, says why, and Resume opens it again", async () => {
    vi.mocked(api.getRun).mockResolvedValueOnce({ ...run, status: "stopped" });
    await renderPage();
    expect(screen.getByTestId("review-read-only")).toHaveTextContent("This run is stopped");
    expect(screen.getByTestId("add-mark")).toBeDisabled();
    expect(screen.getByTestId("submit")).toBeDisabled();
    expect(screen.getByRole("button", { name: "Stop run" })).toBeDisabled();
    expect(document.querySelector("[data-status=stopped]")).not.toBeNull();
    key("[");
    expect(selected()).toEqual([]);
    await act(async () => {
      fireEvent.click(screen.getByTestId("resume-run"));
    });
    expect(api.resumeRun).toHaveBeenCalledWith(7);
    await waitFor(() => expect(screen.queryByTestId("review-read-only")).toBeNull());
    expect(screen.getByTestId("submit")).toBeEnabled();
    expect(screen.queryByTestId("resume-run")).toBeNull();
  });

  it("Enter in the rule box and on a focused trajectory button adds the mark", async () => {
    const user = userEvent.setup({ delay: null });
    await renderPage();
    const cells = document.querySelectorAll(".tl-cell");
    fireEvent.mouseDown(cells[2], { button: 0 });
    fireEvent.mouseOver(cells[3]);
    fireEvent.mouseUp(window);
    await user.click(screen.getByLabelText("A rule"));
    await user.type(screen.getByLabelText("Rule"), "COUNT(action == turn) >= 1");
    await screen.findByTestId("rule-valid");
    await user.keyboard("{Enter}");
    await waitFor(() => expect(api.addMark).toHaveBeenCalledTimes(1));
    expect(vi.mocked(api.addMark).mock.calls[0][2]).toMatchObject({ start_step: 2, end_step: 3, explanation: { kind: "rule", rule: "COUNT(action == turn) >= 1" } });
    // the trajectory button has focus: Enter adds the next mark, it does not pick the trajectory again
    await user.click(screen.getByTestId("traj-1"));
    fireEvent.mouseDown(document.querySelectorAll(".tl-cell")[5], { button: 0 });
    fireEvent.mouseUp(window);
    await user.click(screen.getByLabelText("The actions"));
    screen.getByTestId("traj-1").focus();
    await user.keyboard("{Enter}");
    await waitFor(() => expect(api.addMark).toHaveBeenCalledTimes(2));
    expect(vi.mocked(api.addMark).mock.calls[1][2]).toMatchObject({ trajectory_id: 102, start_step: 5, end_step: 5 });
  });

  it("Shift-click extends the range and its edges resize it, within l", async () => {
    await renderPage();
    const cell = (i: number) => document.querySelector(`.tl-cell[data-step="${i}"]`) as HTMLElement;
    fireEvent.mouseDown(cell(4), { button: 0 });
    fireEvent.mouseUp(window);
    fireEvent.mouseDown(cell(6), { button: 0, shiftKey: true });
    expect(selected()).toEqual([4, 5, 6]);
    fireEvent.mouseDown(cell(12), { button: 0, shiftKey: true });
    expect(selected()).toEqual([4, 5, 6, 7, 8]);
    expect(screen.getByTestId("limit-note")).toHaveTextContent("limited to 5 steps");
    // drag the start edge to the right: the end stays
    fireEvent.mouseDown(screen.getByTestId("tl-handle-start"), { button: 0 });
    fireEvent.mouseOver(cell(6));
    fireEvent.mouseUp(window);
    expect(selected()).toEqual([6, 7, 8]);
    // and the end edge back to the left, past the start: the range turns around the start
    fireEvent.mouseDown(screen.getByTestId("tl-handle-end"), { button: 0 });
    fireEvent.mouseOver(cell(3));
    fireEvent.mouseUp(window);
    expect(selected()).toEqual([3, 4, 5, 6]);
    // hovering tells the step's details
    fireEvent.mouseOver(cell(1));
    expect(screen.getByTestId("tl-hover")).toHaveTextContent("step 1 · action turn (= 1) · R_env 0.000");
  });

  it("selecting a mark of a longer trajectory from a shorter one goes to the mark's first step", async () => {
    const user = userEvent.setup({ delay: null });
    state.marks = [makeMark(8, { trajectory_id: 101, start_step: 15, end_step: 17, explanation: { kind: "action" } })];
    await renderPage();
    await user.click(screen.getByTestId("traj-1")); // 12 steps
    await user.click(await screen.findByText(/Mark 1 · trajectory #1 · steps 15–17/));
    expect(screen.getByTestId("step-counter")).toHaveTextContent("step 15 / 19");
    expect(selected()).toEqual([15, 16, 17]);
  });

  it("moves the selected mark to another trajectory with one PATCH", async () => {
    const user = userEvent.setup({ delay: null });
    state.marks = [makeMark(9, { trajectory_id: 101, start_step: 2, end_step: 4, explanation: { kind: "action" } })];
    vi.mocked(api.updateMark).mockImplementation(async (_r, _i, id, patch) => {
      const m = { ...state.marks.find((x) => x.id === id)!, ...patch } as Mark;
      state.marks = [m];
      return m;
    });
    vi.mocked(api.deleteMark).mockClear();
    await renderPage();
    // a click on the mark on the timeline selects it
    await user.click(await screen.findByRole("button", { name: /1: 2–4/ }));
    expect(screen.getByRole("heading", { name: "Edit mark 1" })).toBeInTheDocument();
    await user.click(screen.getByTestId("traj-1"));
    const cells = document.querySelectorAll(".tl-cell");
    fireEvent.mouseDown(cells[6], { button: 0 });
    fireEvent.mouseOver(cells[8]);
    fireEvent.mouseUp(window);
    await user.click(screen.getByRole("button", { name: "Update mark" }));
    await waitFor(() =>
      expect(api.updateMark).toHaveBeenCalledWith(7, 1, 9, { trajectory_id: 102, start_step: 6, end_step: 8, explanation: { kind: "action" } }),
    );
    expect(api.addMark).not.toHaveBeenCalled();
    expect(api.deleteMark).not.toHaveBeenCalled();
    await waitFor(() => expect(screen.getByTestId("marks")).toHaveTextContent("Mark 1 · trajectory #2 · steps 6–8"));
    // undo puts it back where it was, also with one PATCH
    await user.click(screen.getByTestId("undo"));
    await waitFor(() =>
      expect(api.updateMark).toHaveBeenLastCalledWith(7, 1, 9, { trajectory_id: 101, start_step: 2, end_step: 4, explanation: { kind: "action" } }),
    );
  });
});
