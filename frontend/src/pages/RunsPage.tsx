import { api } from "../api/client";
import { ApiError, errorText } from "../api/errors";
import type { EnvInfo, Run, RunStatus } from "../api/types";
import { NewRunForm } from "../components/NewRunForm";
import { ErrorNote, ProgressBar, StatusBadge } from "../components/StatusBadge";
import { fmtSteps, fmtTime } from "../lib/format";
import { href, navigate } from "../lib/router";
import { useAsync } from "../lib/useAsync";
import { useEffect, useState } from "react";

/** Runs that may be deleted: the API answers 409 for the others (stop them first). */
const DELETABLE: RunStatus[] = ["stopped", "done", "failed"];

function runProgress(r: Run): number {
  const base = Math.max(0, (r.current_iteration || 1) - 1);
  const within = typeof r.progress === "number" ? r.progress : 0;
  return r.n ? Math.min(1, (base + (r.status === "done" ? 1 : within)) / r.n) : 0;
}

export function RunsPage({ envs, showForm }: { envs: EnvInfo[]; showForm: boolean }) {
  const runs = useAsync(() => api.listRuns(), []);
  useEffect(() => {
    const t = setInterval(() => void runs.reload(), 5000);
    return () => clearInterval(t);
  }, [runs.reload]);
  const list = [...(runs.data ?? [])].sort((a, b) => b.id - a.id);
  const [confirming, setConfirming] = useState<number | null>(null);
  const [deleting, setDeleting] = useState<number | null>(null);
  const [deleteError, setDeleteError] = useState<string | null>(null);

  async function deleteRun(id: number) {
    setDeleting(id);
    setDeleteError(null);
    try {
      await api.deleteRun(id);
    } catch (e) {
      if (!(e instanceof ApiError && e.status === 404)) {
        // e.g. 409 "run 3 is running; stop it first ..." or "a worker is still finishing a chunk ...": the API's words
        setDeleteError(errorText(e));
        setDeleting(null);
        return;
      }
      // 404: already gone (deleted elsewhere): drop the row all the same
    }
    runs.setData((rows) => rows?.filter((r) => r.id !== id));
    setConfirming(null);
    setDeleting(null);
    void runs.reload(); // also supersedes a poll that started before the delete
  }
  const envTitle = (n: string) => envs.find((e) => e.name === n)?.title || n;

  return (
    <div className="page">
      {showForm && (
        <NewRunForm
          envs={envs}
          onCreate={(r) => api.createRun(r)}
          speedOf={api.envSpeed}
          onCreated={(r) => navigate(href.run(r.id))}
          onCancel={() => navigate(href.runs())}
        />
      )}
      <section className="card">
        <div className="card-head">
          <h2>Runs</h2>
          {!showForm && (
            <a className="btn primary" href={href.newRun()}>
              New run
            </a>
          )}
        </div>
        <ErrorNote error={runs.error} />
        <ErrorNote error={deleteError} onDismiss={() => setDeleteError(null)} />
        {list.length === 0 && !runs.loading && !runs.error && (
          <div className="empty">
            <p>No runs yet.</p>
            <p className="muted">Start one: pick an environment, keep the paper's defaults or use a tiny k to try the loop quickly.</p>
          </div>
        )}
        {list.length > 0 && (
          <table className="table runs-table" data-testid="runs-table">
            <thead>
              <tr>
                <th>#</th>
                <th>Run</th>
                <th>Environment</th>
                <th>Status</th>
                <th>Iteration</th>
                <th className="w-progress">Progress</th>
                <th>Parameters</th>
                <th>Created</th>
                <th>
                  <span className="sr-only">Actions</span>
                </th>
              </tr>
            </thead>
            <tbody>
              {list.map((r) => (
                <tr key={r.id} className="clickable" onClick={() => navigate(href.run(r.id))}>
                  <td className="mono muted">{r.id}</td>
                  <td>
                    <a href={href.run(r.id)}>{r.name || `Run ${r.id}`}</a>
                    {r.auto && <span className="badge neutral small-badge">simulated user</span>}
                    {r.parent_run_id != null && (
                      <span className="muted small" data-testid="branch-of">
                        {" "}
                        {r.branch_kind === "revert" ? `kept by the revert of run ${r.parent_run_id} to ${r.forked_from_iteration}` : `fork of run ${r.parent_run_id} at ${r.forked_from_iteration}`}
                      </span>
                    )}
                  </td>
                  <td>{envTitle(r.env)}</td>
                  <td>
                    <StatusBadge status={r.status} />
                  </td>
                  <td className="mono">
                    {r.current_iteration || 0} / {r.n}
                  </td>
                  <td>
                    <ProgressBar value={runProgress(r)} label={`Run ${r.id} progress`} />
                  </td>
                  <td className="mono small muted">
                    k={fmtSteps(r.k)} m={r.m} l={r.l} λ={r.lmbda}
                  </td>
                  <td className="small muted">{fmtTime(r.created_at)}</td>
                  <td className="row-actions" onClick={(e) => e.stopPropagation()}>
                    {DELETABLE.includes(r.status) &&
                      (confirming === r.id ? (
                        <span className="confirm-delete" role="group" aria-label={`Confirm deleting run ${r.id}`}>
                          <span className="small">Delete with its feedback?</span>
                          <button
                            type="button"
                            className="btn danger-ghost small"
                            onClick={() => void deleteRun(r.id)}
                            disabled={deleting === r.id}
                          >
                            {deleting === r.id ? "Deleting…" : "Delete"}
                          </button>
                          <button type="button" className="btn ghost small" onClick={() => setConfirming(null)} disabled={deleting === r.id}>
                            Cancel
                          </button>
                        </span>
                      ) : (
                        <button
                          type="button"
                          className="btn ghost small danger-text"
                          onClick={() => {
                            setConfirming(r.id);
                            setDeleteError(null);
                          }}
                          aria-label={`Delete run ${r.id}`}
                        >
                          Delete
                        </button>
                      ))}
                  </td>
                </tr>
              ))}
            </tbody>
          </table>
        )}
      </section>
    </div>
  );
}
