import type { EnvSpeed } from "../api/types";

/** Seconds as "≈ 40 s", "≈ 12 min", "≈ 3.5 h". */
export function fmtDuration(s: number): string {
  if (!Number.isFinite(s) || s < 0) return "–";
  if (s < 90) return `${Math.max(1, Math.round(s))} s`;
  if (s < 90 * 60) return `${Math.round(s / 60)} min`;
  return `${(s / 3600).toFixed(s < 36_000 ? 1 : 0)} h`;
}

/**
 * How long a run of n iterations of k steps takes on this machine's workers, from what they measured
 * (training steps per second, the mean of the other phases); null before any chunk of the env finished.
 * Feedback time (the person's) is not in it; baselines double the training when asked for.
 */
export function estimateRun(speed: EnvSpeed | null | undefined, k: number, n: number, baselines = false): number | null {
  if (!speed?.steps_per_s || !(k > 0) || !(n > 0)) return null;
  const perIteration = k / speed.steps_per_s + (speed.iteration_overhead_s ?? 0) + (speed.feedback_s ?? 0);
  const train = n * perIteration;
  const extra = baselines ? (2 * k * n) / speed.steps_per_s : 0;
  return (speed.start_s ?? 0) + train + extra;
}
