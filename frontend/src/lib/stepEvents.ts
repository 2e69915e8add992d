import type { Trajectory } from "../api/types";
import { gridState } from "../players/GridWorldView";

export type StepEvent = "goal" | "crash";

export const EVENT_LABEL: Record<StepEvent, string> = { goal: "goal reached", crash: "crash" };

type Frame = Record<string, unknown> | null | undefined;

function reachedGoal(frame: Frame): boolean {
  if (!frame || !Array.isArray(frame.agent) || !Array.isArray(frame.goal)) return false;
  const { agent, goal } = gridState(frame);
  return agent[0] === goal[0] && agent[1] === goal[1];
}
const crashed = (frame: Frame): boolean => !!frame && frame.crashed === true;

/**
 * Task events per step, read from the stored frames: what action i led to, seen in the next frame
 * (the final frame after the last step). Goal reached (GridWorld's agent on the goal) and crash
 * (Highway's `crashed`). Steps without an event are null; an env whose frames carry neither gives
 * all nulls.
 */
export function stepEvents(traj: Pick<Trajectory, "steps" | "final">): (StepEvent | null)[] {
  const frames: Frame[] = traj.steps.map((s) => s.frame as Frame);
  const after = (i: number): Frame => (i + 1 < frames.length ? frames[i + 1] : ((traj.final?.frame as Frame) ?? null));
  return frames.map((f, i) => {
    const next = after(i);
    if (crashed(next) && !crashed(f)) return "crash";
    if (reachedGoal(next) && !reachedGoal(f)) return "goal";
    return null;
  });
}
