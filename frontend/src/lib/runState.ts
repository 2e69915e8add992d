import type { Iteration, Run } from "../api/types";

/** Runs that no longer train: their iterations cannot take marks. */
export const RUN_FINISHED = ["stopped", "done", "failed"] as const;

/**
 * The status to show for an iteration, true to its run: an iteration of a stopped run that was
 * training or awaiting feedback is "stopped" (the stored status is what it was when the run stopped),
 * and one of a failed run is "failed".
 */
export function shownIterationStatus(runStatus: string | undefined, itStatus: string): string {
  if (itStatus === "done" || itStatus === "failed") return itStatus;
  if (runStatus === "stopped") return "stopped";
  if (runStatus === "failed") return "failed";
  if (runStatus === "done") return "done";
  return itStatus;
}

/** Why the review page cannot change marks, or null when it can. */
export function readOnlyReason(run: Pick<Run, "status" | "id"> | undefined, it: Pick<Iteration, "status" | "index"> | undefined): string | null {
  if (!run || !it) return "Loading…";
  if (run.status === "stopped") return "This run is stopped: marks cannot change and nothing trains. Resume the run to go on from its last checkpoint.";
  if (run.status === "done") return "This run is finished: its marks are kept as they were submitted.";
  if (run.status === "failed") return "This run failed: marks cannot change. Resume it to try again from its last checkpoint.";
  switch (it.status) {
    case "awaiting_feedback":
      return null;
    case "training":
      return `Iteration ${it.index} is still training; marking opens when its trajectories are ready.`;
    case "shaping":
      return `Iteration ${it.index} was submitted; the feedback is being learned from, so its marks can no longer change.`;
    case "done":
      return `Iteration ${it.index} is done; its marks can no longer change.`;
    case "failed":
      return `Iteration ${it.index} failed; its marks can no longer change.`;
    default:
      return `Iteration ${it.index} is ${String(it.status).replace("_", " ")}; its marks can no longer change.`;
  }
}

export const canResume = (run: Pick<Run, "status"> | undefined): boolean => run?.status === "stopped" || run?.status === "failed";
