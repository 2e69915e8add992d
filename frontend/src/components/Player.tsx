import type { EnvInfo, Trajectory } from "../api/types";
import { GridWorldView, gridState } from "../players/GridWorldView";
import { HighwayView } from "../players/HighwayView";
import { InventoryView } from "../players/InventoryView";
import { FeatureTable } from "../players/FeatureTable";

const Icon = ({ d }: { d: string }) => (
  <svg width="14" height="14" viewBox="0 0 16 16" aria-hidden="true" fill="currentColor">
    <path d={d} />
  </svg>
);
const ICONS = {
  first: "M3 2h2v12H3zM14 2v12L6 8z",
  prev: "M12 2v12L4 8z",
  play: "M4 2l10 6-10 6z",
  pause: "M3 2h4v12H3zM9 2h4v12H9z",
  next: "M4 2v12l8-6z",
  last: "M11 2h2v12h-2zM2 2v12l8-6z",
};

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
  else if (kind === "gridworld")
    view = (
      <GridWorldView
        frame={step.frame}
        features={step.features}
        trail={trajectory.steps.slice(0, current + 1).map((s) => gridState(s.frame, s.features).agent)}
      />
    );
  else if (kind === "highway") view = <HighwayView frame={step.frame} />;
  else if (kind === "inventory")
    view = <InventoryView steps={trajectory.steps} finalFrame={trajectory.final?.frame} current={current} actions={env.actions} />;
  else view = <FeatureTable features={env.features} values={step.features} prev={trajectory.steps[current - 1]?.features} />;

  return (
    <div className="player" data-testid="player">
      <div className={"stage stage-" + kind}>{view}</div>
      <div className="controls">
        <button type="button" className="btn icon" onClick={() => onSeek(0)} aria-label="First step" title="First step">
          <Icon d={ICONS.first} />
        </button>
        <button type="button" className="btn icon" onClick={() => onSeek(current - 1)} aria-label="Previous step" title="Previous step (←)">
          <Icon d={ICONS.prev} />
        </button>
        <button type="button" className="btn icon primary" onClick={onTogglePlay} aria-label={playing ? "Pause" : "Play"} title="Play / pause (space)">
          <Icon d={playing ? ICONS.pause : ICONS.play} />
        </button>
        <button type="button" className="btn icon" onClick={() => onSeek(current + 1)} aria-label="Next step" title="Next step (→)">
          <Icon d={ICONS.next} />
        </button>
        <button type="button" className="btn icon" onClick={() => onSeek(last)} aria-label="Last step" title="Last step">
          <Icon d={ICONS.last} />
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
