import type { EnvInfo, Trajectory } from "../api/types";
import { GridWorldView } from "../players/GridWorldView";
import { HighwayView } from "../players/HighwayView";
import { InventoryView } from "../players/InventoryView";
import { FeatureTable } from "../players/FeatureTable";

export interface PlayerProps {
  env: EnvInfo;
  trajectory: Trajectory;
  current: number;
  playing: boolean;
  onTogglePlay: () => void;
  onSeek: (step: number) => void;
}

export function rendererOf(env: EnvInfo): string {
  if (env.renderer) return env.renderer;
  if (["gridworld", "highway", "inventory"].includes(env.name)) return env.name;
  return "table";
}

/** Draws the state of the current step with play/pause, step buttons and a scrubber. */
export function Player({ env, trajectory, current, playing, onTogglePlay, onSeek }: PlayerProps) {
  const step = trajectory.steps[current];
  const last = trajectory.steps.length - 1;
  const kind = rendererOf(env);
  let view: React.ReactNode;
  if (!step) view = <div className="muted">This trajectory has no steps.</div>;
  else if (kind === "gridworld") view = <GridWorldView frame={step.frame} features={step.features} />;
  else if (kind === "highway") view = <HighwayView frame={step.frame} />;
  else if (kind === "inventory")
    view = <InventoryView steps={trajectory.steps} finalFrame={trajectory.final?.frame} current={current} actions={env.actions} />;
  else view = <FeatureTable features={env.features} values={step.features} prev={trajectory.steps[current - 1]?.features} />;

  return (
    <div className="player" data-testid="player">
      <div className={"stage stage-" + kind}>{view}</div>
      <div className="controls">
        <button type="button" className="btn icon" onClick={() => onSeek(0)} aria-label="First step" title="First step">
          ⏮
        </button>
        <button type="button" className="btn icon" onClick={() => onSeek(current - 1)} aria-label="Previous step" title="Previous step (←)">
          ◀
        </button>
        <button type="button" className="btn icon primary" onClick={onTogglePlay} aria-label={playing ? "Pause" : "Play"} title="Play / pause (space)">
          {playing ? "❚❚" : "▶"}
        </button>
        <button type="button" className="btn icon" onClick={() => onSeek(current + 1)} aria-label="Next step" title="Next step (→)">
          ▶|
        </button>
        <input
          type="range"
          className="scrubber"
          min={0}
          max={Math.max(0, last)}
          value={current}
          aria-label="Scrub through steps"
          onChange={(e) => onSeek(Number(e.target.value))}
        />
        <span className="mono small step-counter" data-testid="step-counter">
          step {current} / {last}
        </span>
      </div>
    </div>
  );
}
