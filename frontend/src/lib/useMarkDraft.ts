import { useCallback, useEffect, useState } from "react";
import type { ExplanationKind, Mark } from "../api/types";
import { draftFromExplanation, emptyDraft, type ExplanationDraft } from "../components/ExplanationEditor";
import type { StepRange } from "./range";

export interface MarkDraft {
  /** the explanation shown in the editor: the selected mark's, else the new mark's */
  draft: ExplanationDraft;
  setDraft: (d: ExplanationDraft) => void;
  /** the mark being edited in place (selected in the list or on the timeline), or null for a new mark */
  editingId: number | null;
  selectionOf: (trajectoryId: number | undefined) => StepRange | null;
  setSelection: (trajectoryId: number, r: StepRange | null) => void;
  /** select a mark: its range and explanation go into the editor */
  edit: (m: Mark) => void;
  /** back to a new mark (the new mark's draft is as it was) */
  stopEdit: () => void;
  /** after a mark was saved: the range is cleared and the next mark starts with no features or rule */
  saved: (trajectoryId: number) => void;
}

/**
 * What is being marked: the range per trajectory and the explanation. The new mark's explanation
 * survives a reload (per run and iteration, this tab only); a selected mark is edited on a copy.
 */
export function useMarkDraft(runId: number, iteration: number, kinds?: ExplanationKind[]): MarkDraft {
  const key = `iters.draft.${runId}.${iteration}`;
  const read = (): ExplanationDraft | null => {
    try {
      const raw = sessionStorage.getItem(key);
      return raw ? (JSON.parse(raw) as ExplanationDraft) : null;
    } catch {
      return null;
    }
  };
  const [newDraft, setNewDraft] = useState<ExplanationDraft | null>(read);
  const [editDraft, setEditDraft] = useState<ExplanationDraft | null>(null);
  const [editingId, setEditingId] = useState<number | null>(null);
  const [selections, setSelections] = useState<Record<number, StepRange | null>>({});

  useEffect(() => {
    setNewDraft(read());
    setEditDraft(null);
    setEditingId(null);
    setSelections({});
    // eslint-disable-next-line react-hooks/exhaustive-deps
  }, [key]);

  const persist = useCallback(
    (d: ExplanationDraft) => {
      setNewDraft(d);
      try {
        sessionStorage.setItem(key, JSON.stringify(d));
      } catch {
        /* storage full or disabled: the draft still lives in memory */
      }
    },
    [key],
  );

  const base = newDraft ?? emptyDraft(kinds);
  const draft = editingId !== null && editDraft ? editDraft : base;
  const setDraft = (d: ExplanationDraft) => (editingId !== null ? setEditDraft(d) : persist(d));

  return {
    draft,
    setDraft,
    editingId,
    selectionOf: (id) => (id === undefined ? null : selections[id] ?? null),
    setSelection: (id, r) => setSelections((s) => ({ ...s, [id]: r })),
    edit: (m) => {
      setEditingId(m.id);
      setEditDraft(draftFromExplanation(m.explanation, base));
      setSelections((s) => ({ ...s, [m.trajectory_id]: { start_step: m.start_step, end_step: m.end_step } }));
    },
    stopEdit: () => {
      setEditingId(null);
      setEditDraft(null);
    },
    saved: (trajectoryId) => {
      if (editingId === null) persist({ ...base, features: [], rule: "" });
      setEditingId(null);
      setEditDraft(null);
      setSelections((s) => ({ ...s, [trajectoryId]: null }));
    },
  };
}
