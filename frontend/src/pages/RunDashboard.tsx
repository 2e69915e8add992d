import { useState } from "react";
import { api, type DownloadedFile } from "../api/client";
import { errorText } from "../api/errors";
import type { EnvInfo, Iteration } from "../api/types";
import { BranchPanel } from "../components/BranchPanel";
import { ActivityNote } from "../components/ActivityNote";
import { ConvergenceChart } from "../components/ConvergenceChart";
import { FeedbackChart } from "../components/FeedbackChart";
import { IterationArtifacts } from "../components/IterationArtifacts";
import { RunParamsList } from "../components/RunParamsList";
import { ErrorNote, ProgressBar, StatusBadge } from "../components/StatusBadge";
import { saveBlob } from "../lib/download";
import { iterationEffects } from "../lib/feedbackEffect";
import { fmtNum, fmtSteps } from "../lib/format";
import { convergenceRows, references } from "../lib/metrics";
import { shownIterationStatus } from "../lib/runState";
import { href } from "../lib/router";
import { useAsync } from "../lib/useAsync";
import { useActivity } from "../lib/useActivity";
import { useRunEvents } from "../lib/useRunEvents";

export function RunDashboard({ runId, envs }: { runId: number; envs: EnvInfo[] }) {
  const run = useAsync(() => api.getRun(runId), [runId]);
  const its = useAsync(() => api.listIterations(runId), [runId]);
  const live = useRunEvents(runId, () => {
    void run.reload();
    void its.reload();
  });
  const [stopError, setStopError] = useState<string | null>(null);
  const [stopping, setStopping] = useState(false);
  const [exporting, setExporting] = useState<string | null>(null);
  const [exportError, setExportError] = useState<string | null>(null);

  const r = run.data;
  const env = envs.find((e) => e.name === r?.env);
  const iterations: Iteration[] = [...(its.data ?? [])].sort((a, b) => a.index - b.index);
  const current = iterations[iterations.length - 1];
  const liveIt = current ? live.iterations[current.index] : undefined;
  const progress = liveIt?.progress ?? current?.progress ?? 0;
  // true to the run: an iteration of a stopped run shows as stopped, not as the phase it stopped in
  const itStatus = current ? shownIterationStatus(r?.status, liveIt?.status ?? current.status) : undefined;
  const stepsDone = liveIt?.steps_done ?? current?.steps_done;
  const rows = convergenceRows(iterations, env?.primary_metric);
  const refs = references(iterations, env?.primary_metric);
  const awaiting = iterations.filter((i) => shownIterationStatus(r?.status, i.status) === "awaiting_feedback");
  const terminal = r && ["stopped", "done", "failed"].includes(r.status);
  // the phase and its figure, or the queue: read while the run trains or waits for a worker
  const activity = useActivity(runId, !!r && !terminal && itStatus !== "awaiting_feedback", `${r?.status}/${current?.index}/${itStatus}`);
  const working = !!activity && !["awaiting_feedback", "stopped", "done", "failed"].includes(activity.phase);

  const stop = async () => {
    if (!r || !window.confirm("Stop this run? The current policy and all feedback are kept.")) return;
    setStopping(true);
    setStopError(null);
    try {
      run.setData(await api.stopRun(r.id));
      void its.reload();
    } catch (e) {
      setStopError(errorText(e));
    } finally {
      setStopping(false);
    }
  };

  const resume = async () => {
    if (!r) return;
    setStopping(true);
    setStopError(null);
    try {
      run.setData(await api.resumeRun(r.id));
      void its.reload();
    } catch (e) {
      setStopError(errorText(e));
    } finally {
      setStopping(false);
    }
  };

  // fetched like every other call (with the bearer token in token mode), then saved from a Blob
  const download = async (label: string, get: (runId: number) => Promise<DownloadedFile>) => {
    if (!r) return;
    setExporting(label);
    setExportError(null);
    try {
      const file = await get(r.id);
      saveBlob(file.blob, file.filename);
    } catch (e) {
      setExportError(`The export failed: ${errorText(e)}`);
    } finally {
      setExporting(null);
    }
  };
  const exportButtons: { label: string; get: (runId: number) => Promise<DownloadedFile> }[] = [
    { label: "Export JSON", get: (id) => api.exportRun(id, "json") },
    { label: "Marks CSV", get: (id) => api.exportRun(id, "csv", "marks") },
    { label: "Metrics CSV", get: (id) => api.exportRun(id, "csv", "iterations") },
    { label: "Parameters CSV", get: (id) => api.exportRun(id, "csv", "params") },
    { label: "Feedback dataset", get: (id) => api.exportDataset(id) },
    { label: "TensorBoard logs", get: (id) => api.downloadTensorboard(id) },
  ];

  if (!r) {
    return (
      <div className="page">
        <ErrorNote error={run.error} />
        {!run.error && <p className="muted">Loading run…</p>}
      </div>
    );
  }
  return (
    <div className="page">
      <nav className="crumbs">
        <a href={href.runs()}>Runs</a> / <span>{r.name || `Run ${r.id}`}</span>
      </nav>
      <section className="card run-head">
        <div className="run-title">
          <h2>{r.name || `Run ${r.id}`}</h2>
          <StatusBadge status={r.status} />
          <span
            className={"live-dot" + (live.connected ? " on" : "")}
            title={live.connected ? "Live updates connected" : live.error ?? "Live updates reconnecting (polling)"}
            data-testid="live-dot"
          />
          {live.error && <span className="muted small">{live.error}</span>}
        </div>
        <div className="kv-row mono small">
          <span>{env?.title ?? r.env}</span>
          <span>k={fmtSteps(r.k)}</span>
          <span>n={r.n}</span>
          <span>m={r.m}</span>
          <span>l={r.l}</span>
          <span>p={fmtSteps(r.p)}</span>
          <span>λ={r.lmbda}</span>
          <span>seed={r.seed}</span>
          <span>{r.auto ? "simulated user" : "human feedback"}</span>
        </div>
        <RunParamsList params={r.params} env={env} />
        {r.error && <ErrorNote error={`The run failed: ${r.error}`} />}
        {current && (
          <div className="chunk">
            <div className="chunk-label">
              <span>
                Iteration {current.index} of {r.n} · <StatusBadge status={itStatus ?? current.status} />
              </span>
              <span className="mono small">
                {working ? "" : itStatus === "training"
                  ? `${Math.round(progress * 100)}%${typeof stepsDone === "number" ? ` · ${fmtSteps(stepsDone)} / ${fmtSteps(r.k)} steps` : ""}`
                  : itStatus === "stopped" && current.status === "training"
                    ? `stopped at ${Math.round(progress * 100)}%; Resume goes on from the last checkpoint`
                    : ""}
              </span>
            </div>
            {working ? (
              <ActivityNote activity={activity} />
            ) : (
              <ProgressBar value={itStatus === "training" || (itStatus === "stopped" && current.status === "training") ? progress : 1} label="Current chunk progress" />
            )}
          </div>
        )}
        {!current && working && <ActivityNote activity={activity} />}
        <div className="actions-row">
          {awaiting.map((i) => (
            <a key={i.index} className="btn primary" href={href.review(r.id, i.index)} data-testid="review-link">
              Review iteration {i.index}
            </a>
          ))}
          <span className="spacer" />
          {exportButtons.map((b) => (
            <button
              key={b.label}
              type="button"
              className="btn ghost small"
              onClick={() => void download(b.label, b.get)}
              disabled={exporting !== null}
              aria-busy={exporting === b.label}
            >
              {exporting === b.label ? "Exporting…" : b.label}
            </button>
          ))}
          {!terminal && (
            <button type="button" className="btn danger-ghost" onClick={stop} disabled={stopping}>
              {stopping ? "Stopping…" : "Stop run"}
            </button>
          )}
          {(r.status === "stopped" || r.status === "failed") && (
            <button type="button" className="btn primary" onClick={() => void resume()} disabled={stopping} data-testid="resume-run">
              {stopping ? "Resuming…" : "Resume run"}
            </button>
          )}
        </div>
        <ErrorNote error={stopError} onDismiss={() => setStopError(null)} />
        <ErrorNote error={exportError} onDismiss={() => setExportError(null)} />
      </section>

      <section className="card">
        <h3>Iterations</h3>
        <ErrorNote error={its.error} />
        <ol className="iter-timeline" data-testid="iteration-timeline">
          {iterations.map((it) => (
            <li key={it.index} className={"iter-node " + it.status}>
              <a href={href.review(r.id, it.index)} title={`Open iteration ${it.index}`}>
                <span className="iter-index">{it.index}</span>
                <span className="iter-body">
                  <StatusBadge status={shownIterationStatus(r.status, live.iterations[it.index]?.status ?? it.status)} />
                  <span className="mono small muted">
                    R_env {fmtNum(rows.find((x) => x.iteration === it.index)?.env)}
                    {env?.has_true_reward !== false && ` · R_true ${fmtNum(rows.find((x) => x.iteration === it.index)?.true)}`}
                    {` · marks ${fmtNum(rows.find((x) => x.iteration === it.index)?.marks ?? null)}`}
                  </span>
                  {shownIterationStatus(r.status, live.iterations[it.index]?.status ?? it.status) === "training" && <ProgressBar value={live.iterations[it.index]?.progress ?? it.progress} />}
                  {it.status === "failed" && it.last_error && <span className="small danger-text iter-error">{it.last_error}</span>}
                </span>
              </a>
              <IterationArtifacts runId={r.id} index={it.index} />
            </li>
          ))}
          {iterations.length === 0 && <li className="muted">Waiting for the worker to start the first iteration…</li>}
        </ol>
      </section>

      <section className="card">
        <h3>Convergence</h3>
        <ConvergenceChart rows={rows} refs={refs} metricName={env?.primary_metric} hasTrue={env?.has_true_reward !== false} />
      </section>

      <BranchPanel
        run={r}
        iterations={iterations}
        env={env}
        onReverted={() => {
          void run.reload();
          void its.reload();
        }}
      />

      <section className="card">
        <h3>What the feedback did</h3>
        <p className="small muted">After each submit, R_s is refitted from the marks: the penalty λ·R_s it gives the marked steps against the other steps of the reviewed trajectories, and their shaped return before and after.</p>
        <FeedbackChart rows={iterationEffects(iterations)} />
      </section>
    </div>
  );
}
