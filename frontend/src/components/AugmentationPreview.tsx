import { useEffect, useState } from "react";
import { api } from "../api/client";
import { errorText } from "../api/errors";
import type { Iteration, Mark, MarkPreview, NewMark, PreviewWindow } from "../api/types";
import { fmtNum } from "../lib/format";
import { ErrorNote } from "./StatusBadge";

function keptText(kept: string[]): string {
  if (kept.includes("rule")) return "windows of the same length that satisfy the rule";
  if (kept.includes("action")) return "the marked actions";
  return `the marked values of ${kept.join(", ")}`;
}

function WindowTable({ w, n, kept }: { w: PreviewWindow; n: number; kept: string[] }) {
  const names = Object.keys(w.final);
  const keptCol = (name: string) => kept.includes(name);
  return (
    <table className="table small mono preview-window" data-testid="preview-window">
      <caption>Window {n + 1}</caption>
      <thead>
        <tr>
          <th>t</th>
          {names.map((f) => (
            <th key={f} className={keptCol(f) ? "kept" : undefined}>
              {f}
            </th>
          ))}
          <th className={kept.includes("action") ? "kept" : undefined}>action</th>
        </tr>
      </thead>
      <tbody>
        {w.steps.map((s, t) => (
          <tr key={t}>
            <td>{t}</td>
            {names.map((f) => (
              <td key={f} className={keptCol(f) ? "kept" : undefined}>
                {fmtNum(s.features[f])}
              </td>
            ))}
            <td className={kept.includes("action") ? "kept" : undefined}>{s.action_name}</td>
          </tr>
        ))}
        <tr className="muted">
          <td>end</td>
          {names.map((f) => (
            <td key={f} className={keptCol(f) ? "kept" : undefined}>
              {fmtNum(w.final[f])}
            </td>
          ))}
          <td />
        </tr>
      </tbody>
    </table>
  );
}

/**
 * "Preview augmentation" for the drafted mark: a sample of the augmented windows it will add (as a feature
 * table, the kept elements highlighted), how many stored windows Algorithm 1 will re-count and the count
 * its own windows get. Nothing is stored; a change to the draft clears the preview.
 */
export function AugmentationPreview({ runId, iteration, mark, disabled }: { runId: number; iteration: number; mark: NewMark | null; disabled?: string | null }) {
  const key = mark ? JSON.stringify(mark) : "";
  const [result, setResult] = useState<{ key: string; preview: MarkPreview } | null>(null);
  const [error, setError] = useState<string | null>(null);
  const [busy, setBusy] = useState(false);
  useEffect(() => setError(null), [key]);
  const preview = result && result.key === key ? result.preview : null;

  const run = async () => {
    if (!mark) return;
    setBusy(true);
    setError(null);
    try {
      setResult({ key, preview: await api.previewMark(runId, iteration, mark) });
    } catch (e) {
      setError(errorText(e));
    } finally {
      setBusy(false);
    }
  };

  return (
    <div className="augmentation-preview" data-testid="augmentation-preview">
      <button type="button" className="btn ghost small" onClick={() => void run()} disabled={!mark || !!disabled || busy} title={disabled ?? "What this mark adds to the feedback buffer"} data-testid="preview-augmentation">
        {busy ? "Previewing…" : "Preview augmentation"}
      </button>
      <ErrorNote error={error} onDismiss={() => setError(null)} />
      {preview && (
        <div data-testid="preview-result">
          <p className="small">
            Adds <strong>{preview.p.toLocaleString()}</strong> windows of {preview.length} step{preview.length === 1 ? "" : "s"}, each keeping {keptText(preview.kept)}; the rest is
            drawn at random within the bounds.
          </p>
          {preview.buffer ? (
            <p className="small" data-testid="preview-recount">
              Algorithm 1 re-counts <strong>{preview.buffer.matched.toLocaleString()}</strong> of the {preview.buffer.buffer_size.toLocaleString()} stored windows (M + 1
              {preview.buffer.matched_marked ? `; ${preview.buffer.matched_marked.toLocaleString()} of them from earlier marks` : ""}); the new windows get M ={" "}
              {fmtNum(preview.buffer.m_a)}. R_s learns −M for them; the shaping adds λ·R_s (λ = {preview.lmbda}).
            </p>
          ) : (
            <p className="small muted">{preview.buffer_note}</p>
          )}
          <p className="muted small">A sample of the windows (the worker draws the random parts from the iteration's seed):</p>
          <div className="preview-windows">
            {preview.sample.map((w, n) => (
              <WindowTable key={n} w={w} n={n} kept={preview.kept} />
            ))}
          </div>
        </div>
      )}
    </div>
  );
}

interface FeedbackStats {
  rs_augmented_per_mark?: number[];
  matched_per_mark?: number[];
  mark_counts?: number[];
}

/** After the refit: per applied mark, the stored windows it re-counted, M_A and what R_s gives its augmented windows. */
export function RefitPenalties({ iteration, marks, lmbda }: { iteration: Iteration | undefined; marks: Mark[]; lmbda: number }) {
  const fb = (iteration?.metrics?.feedback ?? null) as FeedbackStats | null;
  const rs = fb?.rs_augmented_per_mark;
  if (!fb || !rs || rs.length === 0) return null;
  // the worker learns from the applied marks oldest first: its per-mark lists are in that order
  const applied = marks.filter((m) => m.status === "applied").sort((a, b) => a.id - b.id);
  return (
    <section className="card" data-testid="refit-penalties">
      <h3>What R_s learned from each mark</h3>
      <table className="table small">
        <thead>
          <tr>
            <th>Mark</th>
            <th title="stored windows Algorithm 1 re-counted (M + 1)">re-counted</th>
            <th title="the count M its augmented windows got">M</th>
            <th title="mean R_s over its augmented windows after the refit">R_s</th>
            <th title="what the shaping adds per window">λ·R_s</th>
          </tr>
        </thead>
        <tbody>
          {rs.map((v, n) => (
            <tr key={n}>
              <td>{applied[n] ? `${applied[n].start_step}–${applied[n].end_step} (#${applied[n].trajectory_rank + 1})` : n + 1}</td>
              <td className="mono">{fmtNum(fb.matched_per_mark?.[n] ?? null)}</td>
              <td className="mono">{fmtNum(fb.mark_counts?.[n] ?? null)}</td>
              <td className="mono">{fmtNum(v)}</td>
              <td className="mono">{fmtNum(v * lmbda)}</td>
            </tr>
          ))}
        </tbody>
      </table>
    </section>
  );
}
