import type { Activity } from "../api/types";
import { fmtDuration } from "../lib/estimate";
import { ProgressBar } from "./StatusBadge";

const ordinal = (n: number) => `${n}${n % 10 === 1 && n % 100 !== 11 ? "st" : n % 10 === 2 && n % 100 !== 12 ? "nd" : n % 10 === 3 && n % 100 !== 13 ? "rd" : "th"}`;
const num = (v: number) => (v >= 10_000 ? `${(v / 1000).toFixed(v % 1000 === 0 ? 0 : 1)}k` : v.toLocaleString("en-US"));

/** One sentence of what the run is doing while one waits: the phase and how far, or the queue. */
export function activityText(a: Activity): string {
  if (a.phase === "waiting") {
    const where = a.queue_position ? (a.queue_position === 1 ? "next in line" : `${ordinal(a.queue_position)} in line`) : "in line";
    const busy = a.busy > 0 ? ` (the workers are busy with ${a.busy} phase${a.busy === 1 ? "" : "s"} of other runs)` : "";
    return `Queued: waiting for a worker, ${where}${busy}.`;
  }
  const label = a.label.charAt(0).toUpperCase() + a.label.slice(1);
  if (a.total && a.done !== null && a.done !== undefined) {
    const left = a.eta_s !== null && a.eta_s !== undefined ? ` · ≈ ${fmtDuration(a.eta_s)} left` : "";
    return `${label}: ${num(a.done)} / ${num(a.total)} ${a.unit}${left}`;
  }
  return `${label}…`;
}

/** What the run is doing now, with a bar for the phase's own figure (none while it waits). */
export function ActivityNote({ activity }: { activity: Activity | null }) {
  if (!activity || ["awaiting_feedback", "stopped", "done", "failed"].includes(activity.phase)) return null;
  const frac = activity.total ? (activity.done ?? 0) / activity.total : null;
  return (
    <div className="activity" data-testid="activity" data-phase={activity.phase}>
      <span className="small mono">{activityText(activity)}</span>
      {frac !== null && <ProgressBar value={frac} label={activity.label} />}
    </div>
  );
}
