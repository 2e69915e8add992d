import type { IterationStatus, RunStatus } from "../api/types";

export const STATUS_LABEL: Record<string, string> = {
  queued: "Queued",
  running: "Training",
  training: "Training",
  awaiting_feedback: "Awaiting feedback",
  shaping: "Learning from feedback",
  stopped: "Stopped",
  done: "Done",
  failed: "Failed",
};

export function statusTone(s: RunStatus | IterationStatus | string): string {
  switch (s) {
    case "awaiting_feedback":
      return "attention";
    case "running":
    case "training":
    case "shaping":
    case "queued":
      return "busy";
    case "done":
      return "ok";
    case "failed":
      return "danger";
    default:
      return "neutral";
  }
}

export function fmtNum(v: unknown, digits = 2): string {
  if (typeof v !== "number" || !Number.isFinite(v)) return "–";
  if (Number.isInteger(v) && Math.abs(v) < 1e6) return v.toLocaleString("en-US");
  return v.toFixed(digits);
}

export function fmtSteps(v: number): string {
  if (v >= 1000) return `${(v / 1000).toFixed(v % 1000 === 0 ? 0 : 1)}k`;
  return String(v);
}

export function fmtTime(iso?: string | null): string {
  if (!iso) return "";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return "";
  return d.toLocaleString(undefined, { month: "short", day: "numeric", hour: "2-digit", minute: "2-digit" });
}
