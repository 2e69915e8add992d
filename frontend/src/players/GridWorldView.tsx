import type { Step } from "../api/types";

type Frame = Record<string, unknown> | null | undefined;

function pair(v: unknown): [number, number] | null {
  if (Array.isArray(v) && v.length >= 2 && typeof v[0] === "number" && typeof v[1] === "number") return [v[0], v[1]];
  return null;
}

/** Agent, goal and heading from a GridWorld frame, falling back to the state features. */
export function gridState(frame: Frame, features: Step["features"] = {}) {
  const f = frame ?? {};
  const agent = pair(f.agent) ?? [features.agent_x ?? 0, features.agent_y ?? 0];
  const goal = pair(f.goal) ?? [features.goal_x ?? 0, features.goal_y ?? 0];
  const orient = typeof f.orient === "number" ? f.orient : features.orient ?? 0;
  const size = typeof f.size === "number" ? f.size : 5;
  return { agent, goal, orient: ((Math.round(orient) % 4) + 4) % 4, size };
}

const ORIENT = ["north", "east", "south", "west"];

/** A 5×5 (or size×size) grid: y grows downwards; orientation 0 north, clockwise. */
export function GridWorldView({ frame, features, trail = [] }: { frame: Frame; features?: Step["features"]; trail?: [number, number][] }) {
  const { agent, goal, orient, size } = gridState(frame, features);
  const cell = 56;
  const w = size * cell;
  const atGoal = agent[0] === goal[0] && agent[1] === goal[1];
  return (
    <svg
      className="grid-view"
      viewBox={`-4 -4 ${w + 8} ${w + 8}`}
      role="img"
      aria-label={`Agent at (${agent[0]}, ${agent[1]}) facing ${ORIENT[orient]}; goal at (${goal[0]}, ${goal[1]})`}
      data-testid="gridworld-view"
    >
      <rect x={0} y={0} width={w} height={w} rx={6} className="gw-board" />
      {Array.from({ length: size * size }, (_, i) => {
        const x = i % size;
        const y = Math.floor(i / size);
        return <rect key={i} x={x * cell + 2} y={y * cell + 2} width={cell - 4} height={cell - 4} rx={5} className="gw-cell" />;
      })}
      <g transform={`translate(${goal[0] * cell + cell / 2}, ${goal[1] * cell + cell / 2})`}>
        <rect x={-cell / 2 + 4} y={-cell / 2 + 4} width={cell - 8} height={cell - 8} rx={6} className={"gw-goal" + (atGoal ? " reached" : "")} />
        <text y={5} textAnchor="middle" className="gw-goal-text">
          GOAL
        </text>
      </g>
      {trail.length > 1 && (
        <polyline
          className="gw-trail"
          points={trail.map(([x, y]) => `${x * cell + cell / 2},${y * cell + cell / 2}`).join(" ")}
        />
      )}
      <g
        transform={`translate(${agent[0] * cell + cell / 2}, ${agent[1] * cell + cell / 2}) rotate(${orient * 90})`}
        className="gw-agent"
      >
        <circle r={cell * 0.3} />
        <path d={`M 0 ${-cell * 0.38} L ${cell * 0.17} ${-cell * 0.1} L ${-cell * 0.17} ${-cell * 0.1} Z`} className="gw-heading" />
      </g>
    </svg>
  );
}
