import { useCallback, useEffect, useRef, useState } from "react";
import { api } from "../api/client";
import { ApiError, errorText } from "../api/errors";
import type { Explanation, Mark, MarkPatch } from "../api/types";
import { useAsync } from "./useAsync";

/** What a mark says, without its id: what undo puts back. */
export interface MarkBody {
  trajectory_id: number;
  start_step: number;
  end_step: number;
  explanation: Explanation;
}

/** One edit: the mark before (null: it was added) and after (null: it was removed). */
interface Edit {
  label: string;
  before: (MarkBody & { id: number }) | null;
  after: (MarkBody & { id: number }) | null;
}

const bodyOf = (m: Mark): MarkBody & { id: number } => ({
  id: m.id,
  trajectory_id: m.trajectory_id,
  start_step: m.start_step,
  end_step: m.end_step,
  explanation: m.explanation,
});

export interface MarksState {
  marks: Mark[];
  loading: boolean;
  error: string | null;
  /** the page's read-only reason set by a 409 (e.g. submitted or stopped from another tab) */
  conflict: boolean;
  add: (body: MarkBody) => Promise<Mark>;
  /** change a mark (also its trajectory: one PATCH) */
  update: (id: number, patch: MarkPatch & { trajectory_id?: number }) => Promise<Mark>;
  remove: (id: number) => Promise<void>;
  canUndo: boolean;
  canRedo: boolean;
  undoLabel: string | null;
  redoLabel: string | null;
  /** undo the last add/edit/remove through the API; resolves to what was undone */
  undo: () => Promise<string | null>;
  redo: () => Promise<string | null>;
  /** forget the history (after a submit) */
  clearHistory: () => void;
  reload: () => Promise<void>;
}

/**
 * The marks of one iteration, with undo/redo of every add, edit and remove until submit. Undo and redo
 * are requests like any other (a removed mark comes back as a new mark with a new id; the history
 * follows the new id).
 */
export function useMarks(runId: number, iteration: number, onConflict?: () => void): MarksState {
  const q = useAsync(() => api.listMarks(runId, iteration), [runId, iteration]);
  const [undoStack, setUndo] = useState<Edit[]>([]);
  const [redoStack, setRedo] = useState<Edit[]>([]);
  const [error, setError] = useState<string | null>(null);
  const [conflict, setConflict] = useState(false);
  const busy = useRef(false);
  const onConflictRef = useRef(onConflict);
  onConflictRef.current = onConflict;

  useEffect(() => {
    setUndo([]);
    setRedo([]);
    setConflict(false);
  }, [runId, iteration]);

  const marks = q.data ?? [];
  const marksRef = useRef(marks);
  marksRef.current = marks;
  const setMarks = q.setData;

  const fail = (e: unknown): never => {
    if (e instanceof ApiError && e.status === 409) {
      setConflict(true);
      onConflictRef.current?.();
    }
    throw e;
  };

  const rawAdd = async (body: MarkBody): Promise<Mark> => {
    const m = await api.addMark(runId, iteration, body).catch(fail);
    setMarks((prev) => [...(prev ?? []).filter((x) => x.id !== m.id), m]);
    return m;
  };
  const rawUpdate = async (id: number, patch: MarkPatch): Promise<Mark> => {
    const m = await api.updateMark(runId, iteration, id, patch).catch(fail);
    setMarks((prev) => (prev ?? []).map((x) => (x.id === id ? m : x)));
    return m;
  };
  const rawRemove = async (id: number): Promise<void> => {
    await api.deleteMark(runId, iteration, id).catch(fail);
    setMarks((prev) => (prev ?? []).filter((x) => x.id !== id));
  };

  const push = (e: Edit) => {
    setUndo((s) => [...s, e]);
    setRedo([]);
  };

  const add = async (body: MarkBody) => {
    const m = await rawAdd(body);
    push({ label: "add", before: null, after: bodyOf(m) });
    return m;
  };
  const update = async (id: number, patch: MarkPatch) => {
    const old = marksRef.current.find((x) => x.id === id);
    const m = await rawUpdate(id, patch);
    if (old) push({ label: "edit", before: bodyOf(old), after: bodyOf(m) });
    return m;
  };
  const remove = async (id: number) => {
    const old = marksRef.current.find((x) => x.id === id);
    await rawRemove(id);
    if (old) push({ label: "remove", before: bodyOf(old), after: null });
  };

  /** go from `from` to `to`; returns the id the mark has afterwards (null: none) */
  const apply = async (from: Edit["before"], to: Edit["before"]): Promise<number | null> => {
    if (from && !to) {
      await rawRemove(from.id);
      return null;
    }
    if (!from && to) {
      const { id: _old, ...body } = to;
      return (await rawAdd(body)).id;
    }
    if (from && to) {
      const { id: _ignored, ...body } = to;
      return (await rawUpdate(from.id, body)).id;
    }
    return null;
  };
  const renumber = (stack: Edit[], oldId: number, newId: number): Edit[] =>
    stack.map((e) => ({
      ...e,
      before: e.before && e.before.id === oldId ? { ...e.before, id: newId } : e.before,
      after: e.after && e.after.id === oldId ? { ...e.after, id: newId } : e.after,
    }));

  const step = async (dir: "undo" | "redo"): Promise<string | null> => {
    const stack = dir === "undo" ? undoStack : redoStack;
    const e = stack[stack.length - 1];
    if (!e || busy.current) return null;
    busy.current = true;
    setError(null);
    try {
      const [from, to] = dir === "undo" ? [e.after, e.before] : [e.before, e.after];
      const id = await apply(from, to);
      let done: Edit = e;
      const oldId = to?.id;
      let rest = stack.slice(0, -1);
      let other = dir === "undo" ? redoStack : undoStack;
      if (oldId !== undefined && id !== null && id !== oldId) {
        rest = renumber(rest, oldId, id);
        other = renumber(other, oldId, id);
        done = renumber([e], oldId, id)[0];
      }
      if (dir === "undo") {
        setUndo(rest);
        setRedo([...other, done]);
      } else {
        setRedo(rest);
        setUndo([...other, done]);
      }
      return `${dir === "undo" ? "Undid" : "Redid"} ${e.label === "add" ? "adding" : e.label === "edit" ? "the edit of" : "removing"} a mark`;
    } catch (err) {
      setError(errorText(err));
      return null;
    } finally {
      busy.current = false;
    }
  };

  const clearHistory = useCallback(() => {
    setUndo([]);
    setRedo([]);
  }, []);

  const top = (s: Edit[]) => s[s.length - 1]?.label ?? null;
  return {
    marks,
    loading: q.loading,
    error: error ?? q.error ?? null,
    conflict,
    add,
    update,
    remove,
    canUndo: undoStack.length > 0,
    canRedo: redoStack.length > 0,
    undoLabel: top(undoStack),
    redoLabel: top(redoStack),
    undo: () => step("undo"),
    redo: () => step("redo"),
    clearHistory,
    reload: q.reload,
  };
}
