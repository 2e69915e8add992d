import type { Trajectory } from "../api/types";
import { fmtShaping, shapedReturn, stepSum } from "../lib/feedbackEffect";

/**
 * The shown trajectory's returns: R_env, λ·Σ R_s and the shaped return the agent is trained on, under
 * the R_s in force (the one this iteration trained with) and, after a submit, under the refitted one.
 */
export function ShapingSummary({ trajectory, lmbda }: { trajectory: Trajectory; lmbda: number }) {
  const env = stepSum(trajectory.steps, "env_reward");
  const before = stepSum(trajectory.steps, "shaping_before");
  const after = stepSum(trajectory.steps, "shaping");
  return (
    <p className="shaping-summary small mono" data-testid="shaped-return">
      <span title="Σ R_env over the trajectory">R_env {fmtShaping(env, 2)}</span>
      {" · "}
      <span title={`λ = ${lmbda}; the R_s this iteration trained with`}>
        λ·Σ R_s {before === null ? "0 (no feedback learned yet)" : fmtShaping(before, 3)}
      </span>
      {" · "}
      <span title="R_env + λ·R_s: what the agent was trained on">shaped return {fmtShaping(shapedReturn(trajectory, "before"), 3)}</span>
      {after !== null && (
        <span data-testid="shaped-return-after">
          {" "}→ after the refit: λ·Σ R_s {fmtShaping(after, 3)} · shaped return {fmtShaping(shapedReturn(trajectory, "after"), 3)}
        </span>
      )}
    </p>
  );
}
