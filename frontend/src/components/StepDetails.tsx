import type { EnvInfo, Step } from "../api/types";
import { EVENT_LABEL, type StepEvent } from "../lib/stepEvents";
import { FeatureTable, fmt } from "../players/FeatureTable";

export const actionLabel = (env: Pick<EnvInfo, "actions">, a: number, name?: string | null): string => name || env.actions[a] || String(a);

/** The current step: action, rewards (R_env, R_true, what it was trained on, λ·R_s) and the features. */
export function StepDetails({ env, step, prev, index, event }: { env: EnvInfo; step: Step; prev?: Step; index: number; event?: StepEvent | null }) {
  return (
    <div className="step-details" data-testid="step-details">
      <div className="kv">
        <span>step</span>
        <b className="mono">{index}</b>
        <span>action</span>
        <b className="mono">
          {actionLabel(env, step.action, step.action_name)} <span className="muted">(= {step.action})</span>
        </b>
        <span>R_env</span>
        <b className="mono">{fmt(step.env_reward)}</b>
        {typeof step.true_reward === "number" && (
          <>
            <span>R_true</span>
            <b className="mono">{fmt(step.true_reward)}</b>
          </>
        )}
        {typeof step.train_reward === "number" && (
          <>
            <span title="The reward this step was trained on: R_env plus the shaping λ·R_s in force while training">trained on R_env + λ·R_s</span>
            <b className="mono">{fmt(step.train_reward)}</b>
          </>
        )}
        {typeof step.shaping_before === "number" && (
          <>
            <span title="Under the R_s this iteration trained with">λ·R_s in force</span>
            <b className="mono danger-text" data-testid="shaping-before-value">{fmt(step.shaping_before)}</b>
          </>
        )}
        {typeof step.shaping === "number" && (
          <>
            <span title="Under the R_s refitted from this iteration's marks">λ·R_s after the refit</span>
            <b className="mono danger-text" data-testid="shaping-value">{fmt(step.shaping)}</b>
          </>
        )}
        {event && (
          <>
            <span>event</span>
            <b className="mono">{EVENT_LABEL[event]}</b>
          </>
        )}
      </div>
      <FeatureTable features={env.features} values={step.features} prev={prev?.features} />
    </div>
  );
}
