import { useCallback, useEffect, useMemo, useRef, useState } from "react";
import { api } from "../api/client";
import { ApiError, errorText } from "../api/errors";
import type { EnvInfo, Mark, Trajectory } from "../api/types";
import {
  describeExplanation,
  draftFromExplanation,
  draftProblem,
  emptyDraft,
  ExplanationEditor,
  toExplanation,
  type ExplanationDraft,
} from "../components/ExplanationEditor";
import { Player } from "../components/Player";
import type { RuleState } from "../components/RuleInput";
import { ErrorNote, ProgressBar, StatusBadge } from "../components/StatusBadge";
import { Timeline } from "../components/Timeline";
import { FeatureTable, fmt } from "../players/FeatureTable";
import { fmtNum } from "../lib/format";
import { clampStep, rangeLength, withEnd, withStart, type Range } from "../lib/range";
import { href, navigate } from "../lib/router";
import { useAsync } from "../lib/useAsync";
import { useReviewKeys } from "../lib/useReviewKeys";
import { useRunEvents } from "../lib/useRunEvents";

export interface ReviewPageProps {
  runId: number;
  iteration: number;
  envs: EnvInfo[];
  playIntervalMs?: number;
}

/** Review one iteration: play the m ranked trajectories, mark ranges, explain, submit or stop. */
export function ReviewPage({ runId, iteration, envs, playIntervalMs = 350 }: ReviewPageProps) {
  const run = useAsync(() => api.getRun(runId), [runId]);
  const it = useAsync(() => api.getIteration(runId, iteration), [runId, iteration]);
  const trajs = useAsync(() => api.listTrajectories(runId, iteration), [runId, iteration]);
  const marksQ = useAsync(() => api.listMarks(runId, iteration), [runId, iteration]);
  const lastStatus = useRef<string | undefined>(undefined);
  useRunEvents(runId, () => {
    void it.reload();
    void run.reload();
  });
  // fetch the trajectories again when the iteration's status changes (summary saved, shaping added)
  useEffect(() => {
    const s = it.data?.status;
    if (s && lastStatus.current && s !== lastStatus.current) {
      void trajs.reload();
      void marksQ.reload();
    }
    lastStatus.current = s;
  }, [it.data?.status, trajs, marksQ]);

  const env = envs.find((e) => e.name === run.data?.env);
  const l = run.data?.l ?? 5;
  const list: Trajectory[] = useMemo(() => [...(trajs.data ?? [])].sort((a, b) => a.rank - b.rank), [trajs.data]);
  const marks: Mark[] = marksQ.data ?? [];

  const [trajIdx, setTrajIdx] = useState(0);
  const [current, setCurrent] = useState(0);
  const [playing, setPlaying] = useState(false);
  const [selections, setSelections] = useState<Record<number, Range | null>>({});
  const draftKey = `iters.draft.${runId}.${iteration}`;
  const [draft, setDraftState] = useState<ExplanationDraft | null>(() => {
    try {
      const raw = sessionStorage.getItem(draftKey);
      return raw ? (JSON.parse(raw) as ExplanationDraft) : null;
    } catch {
      return null;
    }
  });
  // what is typed survives a reload or leaving the page (per run and iteration, this tab only)
  const setDraft = useCallback(
    (d: ExplanationDraft) => {
      setDraftState(d);
      try {
        sessionStorage.setItem(draftKey, JSON.stringify(d));
      } catch {
        /* storage full or disabled: the draft still lives in memory */
      }
    },
    [draftKey],
  );
  const [ruleState, setRuleState] = useState<RuleState>({ state: "empty" });
  const [selectedMarkId, setSelectedMarkId] = useState<number | null>(null);
  const [editingMarkId, setEditingMarkId] = useState<number | null>(null);
  const [markError, setMarkError] = useState<string | null>(null);
  const [listError, setListError] = useState<string | null>(null);
  const [submitError, setSubmitError] = useState<string | null>(null);
  const [busy, setBusy] = useState<"mark" | "submit" | "stop" | null>(null);
  const [notice, setNotice] = useState<string | null>(null);

  const traj = list[Math.min(trajIdx, Math.max(0, list.length - 1))];
  const length = traj?.steps.length ?? 0;
  const selection = traj ? selections[traj.id] ?? null : null;
  const setSelection = useCallback(
    (r: Range | null) => {
      if (traj) setSelections((s) => ({ ...s, [traj.id]: r }));
    },
    [traj],
  );
  const editable = it.data?.status === "awaiting_feedback";
  const d = draft ?? emptyDraft(env?.explanation_kinds);


  // playback
  useEffect(() => {
    if (!playing) return;
    const t = setInterval(() => {
      setCurrent((c) => {
        if (c >= length - 1) {
          setPlaying(false);
          return c;
        }
        return c + 1;
      });
    }, playIntervalMs);
    return () => clearInterval(t);
  }, [playing, length, playIntervalMs]);

  const seek = useCallback((s: number) => setCurrent(length ? clampStep(s, length) : 0), [length]);
  const pickTraj = (i: number) => {
    setTrajIdx(i);
    setCurrent(0);
    setPlaying(false);
  };

  const trajMarks = marks.filter((m) => traj && m.trajectory_id === traj.id);
  const validateRule = useCallback(
    (rule: string, signal: AbortSignal) =>
      // the run names the environment (the server reads it from there)
      api.validateRule({ rule, run_id: runId, trajectory_id: traj?.id }, signal),
    [runId, traj?.id],
  );
  const highlights = d.kind === "rule" && ruleState.state === "valid" ? ruleState.matches ?? [] : [];
  const problem = !selection ? "Select a range first: drag on the timeline or press [ and ]." : draftProblem(d, ruleState);

  const addMark = async () => {
    if (!editable || !traj || busy) return;
    if (problem) {
      setMarkError(problem);
      return;
    }
    const sel = selection!;
    setBusy("mark");
    setMarkError(null);
    try {
      const body = { start_step: sel.start, end_step: sel.end, explanation: toExplanation(d) };
      const editing = editingMarkId !== null ? marks.find((m) => m.id === editingMarkId) : undefined;
      // an edit of a mark on the same trajectory is a PATCH; moved to another trajectory: add, then remove the old one
      const created =
        editing && editing.trajectory_id === traj.id
          ? await api.updateMark(runId, iteration, editing.id, body)
          : await api.addMark(runId, iteration, { trajectory_id: traj.id, ...body });
      if (editing && editing.trajectory_id !== traj.id) {
        try {
          await api.deleteMark(runId, iteration, editing.id);
        } catch (e) {
          setListError(`The updated mark was saved, but the old one could not be removed: ${errorText(e)}`);
        }
      }
      setEditingMarkId(null);
      setSelectedMarkId(created?.id ?? null);
      setSelection(null);
      setNotice(`${editing ? "Mark updated" : "Mark added"}: steps ${sel.start}–${sel.end}, ${describeExplanation(toExplanation(d))}.`);
      await marksQ.reload();
    } catch (e) {
      setMarkError(errorText(e)); // selection and explanation stay as they were
      if (e instanceof ApiError && e.status === 409) void it.reload(); // e.g. submitted from another tab
    } finally {
      setBusy(null);
    }
  };

  const removeMark = async (id: number | null = selectedMarkId) => {
    if (!editable || id === null) return;
    setListError(null);
    try {
      await api.deleteMark(runId, iteration, id);
      if (selectedMarkId === id) setSelectedMarkId(null);
      if (editingMarkId === id) setEditingMarkId(null);
      marksQ.setData(marks.filter((m) => m.id !== id));
      setNotice("Mark removed.");
      void marksQ.reload();
    } catch (e) {
      setListError(errorText(e));
    }
  };

  const focusMark = (m: Mark) => {
    const i = list.findIndex((t) => t.id === m.trajectory_id);
    if (i >= 0 && i !== trajIdx) pickTraj(i);
    setSelectedMarkId(m.id);
    setSelections((s) => ({ ...s, [m.trajectory_id]: { start: m.start_step, end: m.end_step } }));
    setCurrent(m.start_step);
  };
  const editMark = (m: Mark) => {
    focusMark(m);
    setEditingMarkId(m.id);
    setDraft(draftFromExplanation(m.explanation, d));
  };

  const submit = async () => {
    if (busy) return;
    setBusy("submit");
    setSubmitError(null);
    try {
      await api.submit(runId, iteration);
      navigate(href.run(runId));
    } catch (e) {
      setSubmitError(errorText(e));
    } finally {
      setBusy(null);
    }
  };
  const stop = async () => {
    if (busy || !window.confirm("Stop the run here? Your marks of this iteration are not used.")) return;
    setBusy("stop");
    setSubmitError(null);
    try {
      await api.stopRun(runId);
      navigate(href.run(runId));
    } catch (e) {
      setSubmitError(errorText(e));
    } finally {
      setBusy(null);
    }
  };

  useReviewKeys(
    {
      togglePlay: () => setPlaying((p) => (length ? !p : false)),
      step: (delta) => {
        setPlaying(false);
        setCurrent((c) => (length ? clampStep(c + delta, length) : 0)); // functional: fast key repeat
      },
      setStart: () => editable && length && setSelection(withStart(selection, current, l, length)),
      setEnd: () => editable && length && setSelection(withEnd(selection, current, l, length)),
      addMark: () => void addMark(),
      removeMark: () => void removeMark(),
      escape: () => {
        setSelection(null);
        setEditingMarkId(null);
      },
    },
    !!traj,
  );

  useEffect(() => {
    if (!notice) return;
    const t = setTimeout(() => setNotice(null), 3000);
    return () => clearTimeout(t);
  }, [notice]);

  const loadError = run.error || it.error || trajs.error;
  if (!run.data || !env || !it.data) {
    return (
      <div className="page">
        <ErrorNote error={loadError} />
        {!loadError && <p className="muted">Loading iteration…</p>}
      </div>
    );
  }
  const step = traj?.steps[current];
  const shaping = traj?.steps.map((s) => s.shaping);
  const hasShaping = !!shaping?.some((v) => typeof v === "number");
  const actionName = (a: number, name?: string) => name ?? env.actions[a] ?? String(a);
  const selectedActions = selection && traj ? traj.steps.slice(selection.start, selection.end + 1).map((s) => actionName(s.action, s.action_name)) : [];

  return (
    <div className="page review">
      <nav className="crumbs">
        <a href={href.runs()}>Runs</a> / <a href={href.run(runId)}>{run.data.name || `Run ${runId}`}</a> / <span>Iteration {iteration}</span>
      </nav>
      <div className="review-head">
        <h2>
          Review iteration {iteration} <StatusBadge status={it.data.status} />
        </h2>
        <div className="review-actions">
          {editable && (
            <>
              <button type="button" className="btn danger-ghost" onClick={stop} disabled={!!busy}>
                {busy === "stop" ? "Stopping…" : "Stop run"}
              </button>
              <button type="button" className="btn primary" onClick={submit} disabled={!!busy} data-testid="submit">
                {busy === "submit" ? "Submitting…" : `Submit ${marks.length} mark${marks.length === 1 ? "" : "s"} and continue`}
              </button>
            </>
          )}
        </div>
      </div>
      <ErrorNote error={submitError} onDismiss={() => setSubmitError(null)} />
      {it.data.status === "training" && (
        <div className="card">
          <p>This iteration is still training; its trajectories appear here when it is ready.</p>
          <ProgressBar value={it.data.progress} />
        </div>
      )}
      {!editable && it.data.status !== "training" && (
        <p className="muted small">
          This iteration is {it.data.status === "done" ? "done" : it.data.status.replace("_", " ")}; its marks can no longer be changed.
          {hasShaping && " The red strip under the timeline shows the shaping penalty R_s learned from the feedback."}
        </p>
      )}
      <ErrorNote error={loadError} />
      {it.data.status === "failed" && <ErrorNote error={`This iteration failed${it.data.last_error ? `: ${it.data.last_error}` : "."}`} />}
      {list.length > 0 && traj && (
        <div className="review-grid">
          <aside className="card traj-list" aria-label="Trajectories">
            <h3>Trajectories</h3>
            <ol>
              {list.map((t, i) => {
                const n = marks.filter((m) => m.trajectory_id === t.id).length;
                return (
                  <li key={t.id}>
                    <button type="button" className={"traj-item" + (i === trajIdx ? " active" : "")} onClick={() => pickTraj(i)} data-testid={`traj-${i}`}>
                      <span className="traj-rank">#{t.rank + 1}</span>
                      <span className="traj-meta">
                        <span className="mono small">R_env {fmtNum(t.env_return)}</span>
                        <span className="mono small muted">
                          {t.length} steps{typeof t.true_return === "number" ? ` · R_true ${fmtNum(t.true_return)}` : ""}
                        </span>
                      </span>
                      {n > 0 && <span className="badge attention">{n}</span>}
                    </button>
                  </li>
                );
              })}
            </ol>
          </aside>

          <section className="card stage-card">
            <Player env={env} trajectory={traj} current={current} playing={playing} onTogglePlay={() => setPlaying((p) => !p)} onSeek={(s) => { setPlaying(false); seek(s); }} />
            <Timeline
              length={length}
              maxLen={l}
              current={current}
              selection={selection}
              onSelect={(r) => editable && setSelection(r)}
              onSeek={seek}
              marks={trajMarks.map((m) => ({ id: m.id, start: m.start_step, end: m.end_step, label: `${m.start_step}–${m.end_step}` }))}
              selectedMarkId={selectedMarkId}
              onMarkClick={(id) => {
                const m = marks.find((x) => x.id === id);
                if (m) focusMark(m);
              }}
              highlights={highlights}
              shaping={shaping}
              disabled={!editable}
            />
            <p className="keys muted small">
              <kbd>space</kbd> play/pause · <kbd>←</kbd>
              <kbd>→</kbd> step
              {editable && (
                <>
                  {" "}· <kbd>[</kbd> <kbd>]</kbd> range start/end · <kbd>Enter</kbd> add mark · <kbd>Delete</kbd> remove selected mark · <kbd>Esc</kbd> clear
                </>
              )}
            </p>
            {step && (
              <div className="step-details" data-testid="step-details">
                <div className="kv">
                  <span>action</span>
                  <b className="mono">{actionName(step.action, step.action_name)}</b>
                  <span>R_env</span>
                  <b className="mono">{fmt(step.env_reward)}</b>
                  {typeof step.true_reward === "number" && (
                    <>
                      <span>R_true</span>
                      <b className="mono">{fmt(step.true_reward)}</b>
                    </>
                  )}
                  {typeof step.train_reward === "number" && (
                    <>
                      <span>trained on</span>
                      <b className="mono">{fmt(step.train_reward)}</b>
                    </>
                  )}
                  {typeof step.shaping === "number" && (
                    <>
                      <span>shaping λ·R_s</span>
                      <b className="mono danger-text" data-testid="shaping-value">{fmt(step.shaping)}</b>
                    </>
                  )}
                </div>
                <FeatureTable features={env.features} values={step.features} prev={traj.steps[current - 1]?.features} />
              </div>
            )}
          </section>

          <aside className="side">
            {editable && <section className="card mark-editor" aria-label="Mark editor">
              <h3>{editingMarkId !== null ? "Edit mark" : "New mark"}</h3>
              <p className="mono small" data-testid="mark-range">
                {selection ? `Trajectory #${traj.rank + 1}, steps ${selection.start}–${selection.end} (${rangeLength(selection)} of ≤ ${l})` : "No range selected"}
              </p>
              <ExplanationEditor
                env={env}
                draft={d}
                onChange={setDraft}
                validateRule={validateRule}
                onRuleState={setRuleState}
                selectedActions={selectedActions}
                disabled={!editable}
              />
              <ErrorNote error={markError} onDismiss={() => setMarkError(null)} />
              <div className="form-actions">
                <button type="button" className="btn primary" onClick={() => void addMark()} disabled={!editable || !!busy || !!problem} title={problem ?? "Add the mark (Enter)"} data-testid="add-mark">
                  {busy === "mark" ? "Saving…" : editingMarkId !== null ? "Update mark" : "Add mark"}
                </button>
                {editingMarkId !== null && (
                  <button type="button" className="btn ghost" onClick={() => setEditingMarkId(null)}>
                    Cancel edit
                  </button>
                )}
                {problem && editable && <span className="hint">{problem}</span>}
              </div>
              {notice && <p className="notice" role="status">{notice}</p>}
            </section>}
            <section className="card marks-list" aria-label="Marks">
              <h3>Marks ({marks.length})</h3>
              <ErrorNote error={listError || marksQ.error} onDismiss={() => setListError(null)} />
              {marks.length === 0 && <p className="muted small">No marks yet. Submitting with none is fine: training simply continues.</p>}
              <ul data-testid="marks">
                {marks.map((m) => {
                  const t = list.find((x) => x.id === m.trajectory_id);
                  return (
                    <li key={m.id} className={"mark-item" + (selectedMarkId === m.id ? " active" : "")}>
                      <button type="button" className="mark-body" onClick={() => focusMark(m)}>
                        <span className="mono small">
                          #{t ? t.rank + 1 : "?"} · steps {m.start_step}–{m.end_step}
                        </span>
                        <span className="small">{describeExplanation(m.explanation)}</span>
                        {m.status === "rejected" && (
                          <span className="small danger-text" role="note" data-testid="mark-rejected">
                            Not used: {m.reason}. Edit or remove this mark, then submit again.
                          </span>
                        )}
                      </button>
                      {editable && (
                        <span className="mark-tools">
                          <button type="button" className="btn ghost small" onClick={() => editMark(m)}>
                            Edit
                          </button>
                          <button type="button" className="btn ghost small danger-text" onClick={() => void removeMark(m.id)} aria-label={`Remove mark ${m.start_step}–${m.end_step}`}>
                            Remove
                          </button>
                        </span>
                      )}
                    </li>
                  );
                })}
              </ul>
            </section>
          </aside>
        </div>
      )}
      {list.length === 0 && !trajs.loading && it.data.status !== "training" && !loadError && <p className="muted">No trajectories were stored for this iteration.</p>}
    </div>
  );
}
