import { useCallback, useEffect, useMemo, useRef, useState } from "react";
import { api } from "../api/client";
import { errorText } from "../api/errors";
import type { EnvInfo, Mark, Trajectory } from "../api/types";
import { describeExplanation, draftProblem, toExplanation } from "../components/ExplanationEditor";
import { ActivityNote } from "../components/ActivityNote";
import { FeedbackOutcome } from "../components/FeedbackOutcome";
import { MarkList } from "../components/MarkList";
import { MarkPanel } from "../components/MarkPanel";
import { RefitPenalties } from "../components/AugmentationPreview";
import { Player } from "../components/Player";
import type { RuleState } from "../components/RuleInput";
import { ErrorNote, ProgressBar, StatusBadge } from "../components/StatusBadge";
import { ShapingSummary } from "../components/ShapingSummary";
import { actionLabel, StepDetails } from "../components/StepDetails";
import { limitMessage, Timeline } from "../components/Timeline";
import { TrajectoryList } from "../components/TrajectoryList";
import { markEffects } from "../lib/feedbackEffect";
import { withEndL, withStartL, type Limited, type StepRange } from "../lib/range";
import { href } from "../lib/router";
import { canResume, readOnlyReason, shownIterationStatus } from "../lib/runState";
import { stepEvents } from "../lib/stepEvents";
import { useAsync } from "../lib/useAsync";
import { useMarkDraft } from "../lib/useMarkDraft";
import { useMarks } from "../lib/useMarks";
import { useReviewKeys } from "../lib/useReviewKeys";
import { useActivity } from "../lib/useActivity";
import { useRunEvents } from "../lib/useRunEvents";
import { useTrajectoryPlayback, SPEEDS } from "../lib/useTrajectoryPlayback";

export interface ReviewPageProps {
  runId: number;
  iteration: number;
  envs: EnvInfo[];
  playIntervalMs?: number;
}

/** A message shown for a few seconds. */
function useFlash(ms = 3000): [string | null, (m: string | null) => void] {
  const [msg, setMsg] = useState<string | null>(null);
  useEffect(() => {
    if (!msg) return;
    const t = setTimeout(() => setMsg(null), ms);
    return () => clearTimeout(t);
  }, [msg, ms]);
  return [msg, setMsg];
}

/** Review one iteration: play the m ranked trajectories, mark ranges, explain, submit or stop. */
export function ReviewPage({ runId, iteration, envs, playIntervalMs = 350 }: ReviewPageProps) {
  const run = useAsync(() => api.getRun(runId), [runId]);
  const it = useAsync(() => api.getIteration(runId, iteration), [runId, iteration]);
  const trajs = useAsync(() => api.listTrajectories(runId, iteration), [runId, iteration]);
  const marks = useMarks(runId, iteration, () => {
    void it.reload();
    void run.reload();
  });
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
      void marks.reload();
    }
    lastStatus.current = s;
  }, [it.data?.status, trajs, marks]);

  const env = envs.find((e) => e.name === run.data?.env);
  const l = run.data?.l ?? 5;
  const list: Trajectory[] = useMemo(() => [...(trajs.data ?? [])].sort((a, b) => a.rank - b.rank), [trajs.data]);

  const [trajIdx, setTrajIdx] = useState(0);
  const traj = list[Math.min(trajIdx, Math.max(0, list.length - 1))];
  const length = traj?.steps.length ?? 0;
  const play = useTrajectoryPlayback(length, playIntervalMs);
  const md = useMarkDraft(runId, iteration, env?.explanation_kinds);
  const selection = md.selectionOf(traj?.id);
  const [ruleState, setRuleState] = useState<RuleState>({ state: "empty" });
  const [markError, setMarkError] = useState<string | null>(null);
  const [listError, setListError] = useState<string | null>(null);
  const [submitError, setSubmitError] = useState<string | null>(null);
  const [busy, setBusy] = useState<"mark" | "submit" | "stop" | "resume" | null>(null);
  const [notice, setNotice] = useFlash();
  const [limitNote, setLimitNote] = useFlash();

  const working = run.data?.status !== "stopped" && (it.data?.status === "training" || it.data?.status === "shaping");
  const activity = useActivity(runId, working, it.data?.status);
  const readOnly = readOnlyReason(run.data, it.data);
  const editable = readOnly === null;
  const shown = it.data ? shownIterationStatus(run.data?.status, it.data.status) : undefined;
  const d = md.draft;
  const editingIndex = md.editingId !== null ? marks.marks.findIndex((m) => m.id === md.editingId) : -1;
  const editing = editingIndex >= 0 ? marks.marks[editingIndex] : undefined;

  const pickTraj = (i: number) => {
    if (i === trajIdx) return;
    setTrajIdx(i);
    play.reset();
  };
  const setSel = (r: StepRange | null) => traj && md.setSelection(traj.id, r);
  const applyLimited = (r: Limited) => {
    setSel(r.range);
    setLimitNote(r.clamped ? limitMessage(l) : null);
  };

  const validateRule = useCallback(
    (rule: string, signal: AbortSignal) =>
      // the run names the environment (the server reads it from there)
      api.validateRule({ rule, run_id: runId, trajectory_id: traj?.id }, signal),
    [runId, traj?.id],
  );
  const highlights = d.kind === "rule" && ruleState.state === "valid" ? ruleState.matches ?? [] : [];
  const problem = !selection ? "Select a range first: drag on the timeline or press [ and ]." : draftProblem(d, ruleState);

  const selectMark = (m: Mark) => {
    const i = list.findIndex((t) => t.id === m.trajectory_id);
    if (i >= 0 && i !== trajIdx) {
      setTrajIdx(i);
      play.reset();
    }
    md.edit(m);
    play.seek(m.start_step, i >= 0 ? list[i].steps.length : undefined);
  };

  const saveMark = async () => {
    if (!editable || !traj || busy) return;
    if (problem) {
      setMarkError(problem);
      return;
    }
    const sel = selection!;
    setBusy("mark");
    setMarkError(null);
    try {
      const body = { ...sel, explanation: toExplanation(d) };
      if (editing) {
        // one PATCH, also when the mark moves to another trajectory
        const moved = editing.trajectory_id !== traj.id;
        await marks.update(editing.id, moved ? { ...body, trajectory_id: traj.id } : body);
        setNotice(`Mark ${editingIndex + 1} updated${moved ? ` and moved to trajectory #${traj.rank + 1}` : ""}: steps ${sel.start_step}–${sel.end_step}, ${describeExplanation(body.explanation)}.`);
        md.stopEdit();
        md.setSelection(traj.id, null);
      } else {
        await marks.add({ trajectory_id: traj.id, ...body });
        setNotice(`Mark added: steps ${sel.start_step}–${sel.end_step}, ${describeExplanation(body.explanation)}.`);
        md.saved(traj.id);
      }
    } catch (e) {
      setMarkError(errorText(e)); // selection and explanation stay as they were
    } finally {
      setBusy(null);
    }
  };

  const removeMark = async (m: Mark | undefined = editing) => {
    if (!editable || !m) return;
    setListError(null);
    try {
      await marks.remove(m.id);
      if (md.editingId === m.id) {
        md.stopEdit();
        md.setSelection(m.trajectory_id, null);
      }
      setNotice("Mark removed. Undo (Ctrl+Z) brings it back.");
    } catch (e) {
      setListError(errorText(e));
    }
  };

  const undoRedo = async (dir: "undo" | "redo") => {
    if (!editable) return;
    md.stopEdit();
    const done = await (dir === "undo" ? marks.undo() : marks.redo());
    if (done) setNotice(`${done}.`);
  };

  const submit = async () => {
    if (busy || !editable) return;
    setBusy("submit");
    setSubmitError(null);
    try {
      await api.submit(runId, iteration);
      marks.clearHistory();
      // stay here: the page follows the refit and shows what it changed on the marked steps
      md.stopEdit();
      setNotice("Submitted: R_s is being refitted from your marks.");
      void it.reload();
      void run.reload();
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
      run.setData(await api.stopRun(runId));
      void it.reload();
    } catch (e) {
      setSubmitError(errorText(e));
    } finally {
      setBusy(null);
    }
  };
  const resume = async () => {
    if (busy) return;
    setBusy("resume");
    setSubmitError(null);
    try {
      run.setData(await api.resumeRun(runId));
      void it.reload();
      void trajs.reload();
      void marks.reload();
    } catch (e) {
      setSubmitError(errorText(e));
    } finally {
      setBusy(null);
    }
  };

  useReviewKeys(
    {
      togglePlay: play.toggle,
      step: play.step,
      seek: (where) => play.seek(where === "first" ? 0 : length - 1),
      setStartStep: () => editable && length && applyLimited(withStartL(selection, play.current, l, length)),
      setEndStep: () => editable && length && applyLimited(withEndL(selection, play.current, l, length)),
      addMark: () => void saveMark(),
      removeMark: () => void removeMark(),
      undo: () => void undoRedo("undo"),
      redo: () => void undoRedo("redo"),
      escape: () => {
        setSel(null);
        md.stopEdit();
        setLimitNote(null);
      },
    },
    !!traj,
  );

  const loadError = run.error || it.error || trajs.error;
  if (!run.data || !env || !it.data) {
    return (
      <div className="page">
        <ErrorNote error={loadError} />
        {!loadError && <p className="muted">Loading iteration…</p>}
      </div>
    );
  }
  const r = run.data;
  const step = traj?.steps[play.current];
  const shaping = traj?.steps.map((s) => s.shaping);
  const shapingBefore = traj?.steps.map((s) => s.shaping_before);
  const hasShaping = !!shaping?.some((v) => typeof v === "number");
  const effects = markEffects(it.data);
  const submitted = it.data.status === "shaping" || (it.data.status === "done" && !!it.data.submitted_at);
  const events = traj ? stepEvents(traj) : [];
  const selectedActions = selection && traj ? traj.steps.slice(selection.start_step, selection.end_step + 1).map((s) => actionLabel(env, s.action, s.action_name)) : [];
  const trajMarks = marks.marks.filter((m) => traj && m.trajectory_id === traj.id);
  const number = (m: Mark) => marks.marks.findIndex((x) => x.id === m.id) + 1;
  const isLast = it.data.index >= r.n;
  const awaiting = it.data.status === "awaiting_feedback";

  return (
    <div className="page review">
      <nav className="crumbs">
        <a href={href.runs()}>Runs</a> / <a href={href.run(runId)}>{r.name || `Run ${runId}`}</a> / <span>Iteration {iteration}</span>
      </nav>
      <div className="review-head">
        <h2>
          Review iteration {iteration} <StatusBadge status={shown ?? it.data.status} />
          {r.status !== "awaiting_feedback" && r.status !== "running" && shown !== r.status && (
            <>
              {" "}
              <span className="small muted">run</span> <StatusBadge status={r.status} />
            </>
          )}
        </h2>
        <div className="review-actions">
          {canResume(r) && (
            <button type="button" className="btn primary" onClick={() => void resume()} disabled={!!busy} data-testid="resume-run">
              {busy === "resume" ? "Resuming…" : "Resume run"}
            </button>
          )}
          {(awaiting || r.status === "stopped") && (
            <>
              <button type="button" className="btn danger-ghost" onClick={stop} disabled={!editable || !!busy} title={readOnly ?? "Stop the run here"}>
                {busy === "stop" ? "Stopping…" : "Stop run"}
              </button>
              <button
                type="button"
                className="btn primary"
                onClick={submit}
                disabled={!editable || !!busy}
                title={readOnly ?? (isLast ? "Submit the marks; this is the last iteration" : "Submit the marks and train the next iteration")}
                data-testid="submit"
              >
                {busy === "submit"
                  ? "Submitting…"
                  : `Submit ${marks.marks.length} mark${marks.marks.length === 1 ? "" : "s"}${isLast ? " and finish" : " and continue"}`}
              </button>
            </>
          )}
        </div>
      </div>
      <ErrorNote error={submitError} onDismiss={() => setSubmitError(null)} />
      {readOnly && (
        <p className={"read-only-note small" + (r.status === "stopped" || r.status === "failed" ? " warn" : " muted")} data-testid="review-read-only" role="note">
          {readOnly}
          {hasShaping && " The red λ·R_s lanes under the timeline show the shaping penalty before and after R_s was refitted from the feedback."}
        </p>
      )}
      {it.data.status === "training" && r.status !== "stopped" && (
        <div className="card">
          <p>This iteration is still training; its trajectories appear here when it is ready.</p>
          {activity && activity.iteration === iteration ? <ActivityNote activity={activity} /> : <ProgressBar value={it.data.progress} />}
        </div>
      )}
      <ErrorNote error={loadError} />
      {submitted && <FeedbackOutcome runId={runId} iteration={it.data} activity={activity} last={isLast} nextReady={r.status === "awaiting_feedback" && r.current_iteration > iteration} />}
      {it.data.status === "failed" && <ErrorNote error={`This iteration failed${it.data.last_error ? `: ${it.data.last_error}` : "."}`} />}
      {list.length > 0 && traj && (
        <div className="review-grid">
          <TrajectoryList trajectories={list} active={trajIdx} marks={marks.marks} onPick={pickTraj} primaryMetric={env.primary_metric} />

          <section className="card stage-card">
            <Player env={env} trajectory={traj} current={play.current} playing={play.playing} onTogglePlay={play.toggle} onSeek={play.seek} />
            <label className="speed small muted">
              speed{" "}
              <select value={play.speed} onChange={(e) => play.setSpeed(Number(e.target.value))} aria-label="Playback speed">
                {SPEEDS.map((s) => (
                  <option key={s} value={s}>
                    {s}×
                  </option>
                ))}
              </select>
            </label>
            <Timeline
              length={length}
              maxLen={l}
              current={play.current}
              selection={selection}
              onSelect={(range, clamped) => {
                if (!editable) return;
                setSel(range);
                if (!clamped) setLimitNote(null);
              }}
              onSeek={play.seek}
              marks={trajMarks.map((m) => ({ id: m.id, start_step: m.start_step, end_step: m.end_step, label: `${number(m)}: ${m.start_step}–${m.end_step}` }))}
              selectedMarkId={md.editingId}
              onMarkClick={(id) => {
                const m = marks.marks.find((x) => x.id === id);
                if (m) selectMark(m);
              }}
              highlights={highlights}
              shaping={shaping}
              shapingBefore={shapingBefore}
              lanes={{
                actions: traj.steps.map((s) => ({ value: s.action, name: actionLabel(env, s.action, s.action_name) })),
                rewards: traj.steps.map((s) => s.env_reward),
                events,
                actionNames: env.actions,
              }}
              limitNote={limitNote}
              disabled={!editable}
            />
            <ShapingSummary trajectory={traj} lmbda={r.lmbda} />
            <p className="keys muted small">
              <kbd>space</kbd> play/pause · <kbd>←</kbd>
              <kbd>→</kbd> step · <kbd>Home</kbd> <kbd>End</kbd> first/last
              {editable && (
                <>
                  {" "}· <kbd>[</kbd> <kbd>]</kbd> range start/end · <kbd>Enter</kbd> add/update mark · <kbd>Delete</kbd> remove selected mark ·{" "}
                  <kbd>Ctrl+Z</kbd> undo · <kbd>Esc</kbd> clear
                </>
              )}
            </p>
          </section>

          <aside className="side">
            <MarkPanel
              env={env}
              trajectoryRank={traj.rank}
              selection={selection}
              l={l}
              draft={d}
              onDraft={md.setDraft}
              validateRule={validateRule}
              onRuleState={setRuleState}
              selectedActions={selectedActions}
              editingNumber={editing ? editingIndex + 1 : null}
              readOnly={readOnly}
              problem={problem}
              busy={busy === "mark"}
              error={markError}
              onDismissError={() => setMarkError(null)}
              notice={notice}
              onSave={() => void saveMark()}
              preview={{
                runId,
                iteration,
                mark: !problem && selection ? { trajectory_id: traj.id, ...selection, explanation: toExplanation(d) } : null,
              }}
              onCancelEdit={() => {
                md.stopEdit();
                setSel(null);
              }}
              onRemove={() => void removeMark()}
              canUndo={marks.canUndo}
              canRedo={marks.canRedo}
              onUndo={() => void undoRedo("undo")}
              onRedo={() => void undoRedo("redo")}
            />
            <MarkList
              marks={marks.marks}
              trajectories={list}
              selectedId={md.editingId}
              effects={effects}
              editable={editable}
              error={listError || marks.error}
              onDismissError={() => setListError(null)}
              onSelect={selectMark}
              onRemove={(m) => void removeMark(m)}
            />
            <RefitPenalties iteration={it.data} marks={marks.marks} lmbda={r.lmbda} />
          </aside>
          {step && (
            <section className="card step-card">
              <StepDetails env={env} step={step} prev={traj.steps[play.current - 1]} index={play.current} event={events[play.current]} />
            </section>
          )}
        </div>
      )}
      {list.length === 0 && !trajs.loading && it.data.status !== "training" && !loadError && <p className="muted">No trajectories were stored for this iteration.</p>}
    </div>
  );
}
