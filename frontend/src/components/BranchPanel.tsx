import { useState } from "react";
import { CartesianGrid, Legend, Line, LineChart, ResponsiveContainer, Tooltip, XAxis, YAxis } from "recharts";
import { api } from "../api/client";
import { errorText } from "../api/errors";
import type { BranchFamily, EnvInfo, Iteration, Run } from "../api/types";
import { fmtNum } from "../lib/format";
import { convergenceRows } from "../lib/metrics";
import { href, navigate } from "../lib/router";
import { useAsync } from "../lib/useAsync";
import { ErrorNote, StatusBadge } from "./StatusBadge";

const COLORS = ["var(--accent)", "#16a34a", "#d97706", "#9333ea", "#dc2626", "#0891b2", "#64748b"];
// a branch starts at an iteration whose agent is trained; a run goes back only while no worker is on it
const BRANCHABLE = ["awaiting_feedback", "shaping", "done"];
const REVERTIBLE_RUN = ["awaiting_feedback", "stopped", "done", "failed"];

export function branchLabel(r: Run): string {
  const name = r.name || `Run ${r.id}`;
  if (r.parent_run_id == null) return name;
  return r.branch_kind === "revert" ? `${name} (kept by the revert of run ${r.parent_run_id})` : name;
}

/** One row per iteration, one column per branch: the return each branch reached there. */
export function familyRows(family: BranchFamily, hasTrue: boolean): Record<string, number | null>[] {
  const byIteration = new Map<number, Record<string, number | null>>();
  for (const b of family.runs) {
    const its: Iteration[] = b.iterations.map((i) => ({ ...i, marks_count: i.n_marks }));
    for (const row of convergenceRows(its, null)) {
      const entry = byIteration.get(row.iteration) ?? { iteration: row.iteration };
      entry[`run_${b.run.id}`] = hasTrue ? row.true ?? row.env : row.env;
      byIteration.set(row.iteration, entry);
    }
  }
  return [...byIteration.values()].sort((a, b) => (a.iteration ?? 0) - (b.iteration ?? 0));
}

/**
 * Branches of the feedback: fork the run at an iteration (a new run from the same agent, with marks of
 * its own from there) or revert it to one (its later iterations are kept as a branch), and every branch
 * of the family on one chart.
 */
export function BranchPanel({ run, iterations, env, onReverted }: { run: Run; iterations: Iteration[]; env?: EnvInfo; onReverted: () => void }) {
  const family = useAsync(() => api.branchFamily(run.id), [run.id, run.updated_at]);
  const [busy, setBusy] = useState<string | null>(null);
  const [error, setError] = useState<string | null>(null);
  const hasTrue = env?.has_true_reward !== false;
  const fam = family.data;
  const rows = fam ? familyRows(fam, hasTrue) : [];
  const last = iterations[iterations.length - 1];

  const fork = async (i: number) => {
    setBusy(`fork-${i}`);
    setError(null);
    try {
      const f = await api.forkRun(run.id, i);
      navigate(href.review(f.id, i));
    } catch (e) {
      setError(errorText(e));
    } finally {
      setBusy(null);
    }
  };
  const revert = async (i: number) => {
    if (!window.confirm(`Take this run back to iteration ${i}? Its iterations as they are now are kept as a new branch.`)) return;
    setBusy(`revert-${i}`);
    setError(null);
    try {
      await api.revertRun(run.id, i);
      onReverted();
      void family.reload();
    } catch (e) {
      setError(errorText(e));
    } finally {
      setBusy(null);
    }
  };
  const canRevert = (it: Iteration) =>
    REVERTIBLE_RUN.includes(run.status) && !(it.index === last?.index && it.status === "awaiting_feedback");

  return (
    <section className="card" data-testid="branch-panel">
      <h3>Branches</h3>
      <p className="muted small">
        Fork an iteration to try other marks from the same agent (feedback buffer and R_s as they were before that iteration's feedback); revert to
        go back to it, keeping what came after as a branch.
      </p>
      {run.parent_run_id != null && (
        <p className="small" data-testid="branch-origin">
          {run.branch_kind === "revert" ? "Kept when " : "Forked from "}
          <a href={href.run(run.parent_run_id)}>run {run.parent_run_id}</a>
          {run.branch_kind === "revert" ? ` went back to iteration ${run.forked_from_iteration}` : ` at iteration ${run.forked_from_iteration}`}
        </p>
      )}
      <table className="table small" data-testid="branch-points">
        <thead>
          <tr>
            <th>Iteration</th>
            <th>Status</th>
            <th>{hasTrue ? "R_true" : "R_env"}</th>
            <th />
          </tr>
        </thead>
        <tbody>
          {iterations
            .filter((it) => BRANCHABLE.includes(it.status))
            .map((it) => (
              <tr key={it.index}>
                <td>{it.index}</td>
                <td>
                  <StatusBadge status={it.status} />
                </td>
                <td className="mono">{fmtNum(convergenceRows([it], null)[0]?.[hasTrue ? "true" : "env"] ?? null)}</td>
                <td>
                  <button type="button" className="btn ghost small" onClick={() => void fork(it.index)} disabled={busy !== null} data-testid={`fork-${it.index}`}>
                    {busy === `fork-${it.index}` ? "Forking…" : "Fork here"}
                  </button>
                  {canRevert(it) && (
                    <button type="button" className="btn ghost small" onClick={() => void revert(it.index)} disabled={busy !== null} data-testid={`revert-${it.index}`}>
                      {busy === `revert-${it.index}` ? "Reverting…" : "Revert to here"}
                    </button>
                  )}
                </td>
              </tr>
            ))}
        </tbody>
      </table>
      <ErrorNote error={error} onDismiss={() => setError(null)} />
      {fam && fam.runs.length > 1 && (
        <>
          <h4>The branch family: {hasTrue ? "R_true" : "R_env"} per iteration</h4>
          <ul className="branch-list small" data-testid="branch-list">
            {fam.runs.map((b, n) => (
              <li key={b.run.id}>
                <span className="swatch" style={{ background: COLORS[n % COLORS.length] }} />{" "}
                {b.run.id === run.id ? <strong>{branchLabel(b.run)}</strong> : <a href={href.run(b.run.id)}>{branchLabel(b.run)}</a>}{" "}
                <StatusBadge status={b.run.status} />
              </li>
            ))}
          </ul>
          <div style={{ width: "100%", height: 220 }} data-testid="branch-chart">
            <ResponsiveContainer>
              <LineChart data={rows} margin={{ top: 8, right: 16, bottom: 0, left: -8 }}>
                <CartesianGrid stroke="var(--line)" vertical={false} />
                <XAxis dataKey="iteration" tick={{ fontSize: 11 }} allowDecimals={false} />
                <YAxis tick={{ fontSize: 11 }} domain={["auto", "auto"]} />
                <Tooltip />
                <Legend wrapperStyle={{ fontSize: 12 }} />
                {fam.runs.map((b, n) => (
                  <Line
                    key={b.run.id}
                    dataKey={`run_${b.run.id}`}
                    name={`run ${b.run.id}`}
                    stroke={COLORS[n % COLORS.length]}
                    strokeWidth={b.run.id === run.id ? 3 : 1.5}
                    dot={{ r: 3 }}
                    connectNulls
                    isAnimationActive={false}
                  />
                ))}
              </LineChart>
            </ResponsiveContainer>
          </div>
        </>
      )}
      {family.error && <p className="muted small">The branch family could not be loaded: {family.error}</p>}
    </section>
  );
}
