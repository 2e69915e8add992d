import { useState } from "react";
import { api } from "../api/client";
import { errorText } from "../api/errors";
import type { Artifact } from "../api/types";
import { saveBlob } from "../lib/download";
import { ErrorNote } from "./StatusBadge";

/** Bytes as B / KB / MB with one decimal above a kilobyte. */
export function fmtBytes(n: number): string {
  if (n < 1024) return `${n} B`;
  if (n < 1024 * 1024) return `${(n / 1024).toFixed(1)} KB`;
  return `${(n / (1024 * 1024)).toFixed(1)} MB`;
}

/**
 * An iteration's downloadable files (the agent, R_s with its layout, the feedback buffer): listed when
 * the person opens the disclosure, each fetched with the API's auth and saved under the server's name.
 */
export function IterationArtifacts({ runId, index }: { runId: number; index: number }) {
  const [items, setItems] = useState<Artifact[] | null>(null);
  const [error, setError] = useState<string | null>(null);
  const [busy, setBusy] = useState<string | null>(null);

  const load = async () => {
    setError(null);
    try {
      setItems(await api.listArtifacts(runId, index));
    } catch (e) {
      setError(`Could not list the files: ${errorText(e)}`);
    }
  };
  const download = async (name: string) => {
    setBusy(name);
    setError(null);
    try {
      const file = await api.downloadArtifact(runId, index, name);
      saveBlob(file.blob, file.filename);
    } catch (e) {
      setError(`The download failed: ${errorText(e)}`);
    } finally {
      setBusy(null);
    }
  };

  return (
    <details
      className="iter-files small"
      data-testid={`artifacts-${index}`}
      onToggle={(e) => {
        if ((e.currentTarget as HTMLDetailsElement).open) void load();
      }}
    >
      <summary>Files</summary>
      {items === null && !error && <span className="muted">Loading…</span>}
      {items !== null && items.length === 0 && <span className="muted">No files yet.</span>}
      {items !== null && items.length > 0 && (
        <ul className="iter-files-list">
          {items.map((a) => (
            <li key={a.name}>
              <button
                type="button"
                className="btn ghost small"
                title={a.description}
                onClick={() => void download(a.name)}
                disabled={busy !== null}
                aria-busy={busy === a.name}
              >
                {busy === a.name ? "Downloading…" : a.name}
              </button>
              <span className="mono muted">{fmtBytes(a.size)}</span>
              {a.source_iteration !== index && <span className="muted"> (from iteration {a.source_iteration})</span>}
            </li>
          ))}
        </ul>
      )}
      <ErrorNote error={error} onDismiss={() => setError(null)} />
    </details>
  );
}
