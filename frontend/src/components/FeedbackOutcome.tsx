import type { Activity, Iteration } from "../api/types";
import { fmtShaping, iterationEffects, signed } from "../lib/feedbackEffect";
import { href } from "../lib/router";
import { ActivityNote } from "./ActivityNote";

export interface FeedbackOutcomeProps {
  runId: number;
  iteration: Iteration;
  /** what the worker is doing with the marks (augmenting, fitting R_s), while it does */
  activity?: Activity | null;
  /** the run's last iteration: no next one to review */
  last: boolean;
  nextReady: boolean;
}

/**
 * After a submit, on the review page itself: while the marks are learned from, what is happening; once
 * R_s is refitted, what it changed on the marked steps against the unmarked ones, and where to go next.
 */
export function FeedbackOutcome({ runId, iteration, activity, last, nextReady }: FeedbackOutcomeProps) {
  if (iteration.status === "shaping") {
    return (
      <div className="card feedback-outcome" data-testid="feedback-outcome" data-state="learning">
        <p>Learning from your marks: augmenting them, updating the feedback buffer and refitting R_s. The change on the marked steps appears here when it is done.</p>
        {activity && activity.iteration === iteration.index && <ActivityNote activity={activity} />}
      </div>
    );
  }
  const e = iterationEffects([iteration])[0];
  if (iteration.status !== "done" || !e) return null;
  const per = (b: number | null, a: number | null) =>
    b === null || a === null ? "–" : `${fmtShaping(b)} → ${fmtShaping(a)} (${signed(a - b, 3)})`;
  return (
    <div className="card feedback-outcome" data-testid="feedback-outcome" data-state="done">
      <h3>What the feedback did</h3>
      <p className="small">
        λ·R_s per step, under the R_s this iteration trained with → under the refitted one (the red lanes show both per step; each mark in the list shows its own change):
      </p>
      <ul className="small mono">
        <li data-testid="effect-marked">marked steps ({e.markedSteps}): {per(e.markedBefore, e.markedAfter)}</li>
        <li data-testid="effect-unmarked">unmarked steps: {per(e.unmarkedBefore, e.unmarkedAfter)}</li>
        <li>shaped return of the summary (mean): {per(e.shapedBefore, e.shapedAfter)}</li>
      </ul>
      <p className="small">
        {last ? (
          <a href={href.run(runId)}>The run is finished: see its dashboard</a>
        ) : nextReady ? (
          <a className="btn primary" href={href.review(runId, iteration.index + 1)} data-testid="next-review">
            Review iteration {iteration.index + 1}
          </a>
        ) : (
          <>
            Iteration {iteration.index + 1} is training with this R_s; <a href={href.run(runId)}>follow it on the dashboard</a>.
          </>
        )}
      </p>
    </div>
  );
}
