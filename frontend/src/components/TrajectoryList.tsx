import type { Mark, Trajectory } from "../api/types";
import { fmtNum } from "../lib/format";
import { metricName, metricTitle } from "../lib/metricNames";

/** The trajectory's task metrics in words, the primary one first ("Turns 12"; units and which way is better on hover). */
function metricsOf(metrics: Record<string, unknown>, primary?: string | null): { main: string | null; all: string } {
  const keys = Object.keys(metrics).filter((k) => typeof metrics[k] === "number");
  keys.sort((a, b) => (a === primary ? -1 : b === primary ? 1 : 0));
  const say = (k: string) => `${metricName(k).label} ${fmtNum(metrics[k])}`;
  return { main: keys.length ? say(keys[0]) : null, all: keys.map((k) => `${metricTitle(k)}: ${fmtNum(metrics[k])}`).join("\n") };
}

export interface TrajectoryListProps {
  trajectories: Trajectory[];
  active: number;
  marks: Mark[];
  onPick: (i: number) => void;
  /** the environment's main task metric, shown on each trajectory */
  primaryMetric?: string | null;
}

/** The m ranked trajectories of the iteration; a click picks one (Enter on a focused one adds the mark instead). */
export function TrajectoryList({ trajectories, active, marks, onPick, primaryMetric }: TrajectoryListProps) {
  return (
    <aside className="card traj-list" aria-label="Trajectories">
      <h3>Trajectories</h3>
      <ol>
        {trajectories.map((t, i) => {
          const n = marks.filter((m) => m.trajectory_id === t.id).length;
          const tm = metricsOf(t.metrics ?? {}, primaryMetric);
          return (
            <li key={t.id}>
              <button
                type="button"
                className={"traj-item" + (i === active ? " active" : "")}
                onClick={() => onPick(i)}
                aria-pressed={i === active}
                data-review-keys="true"
                data-testid={`traj-${i}`}
                title={tm.all || undefined}
              >
                <span className="traj-rank">#{t.rank + 1}</span>
                <span className="traj-meta">
                  <span className="mono small">R_env {fmtNum(t.env_return)}</span>
                  <span className="mono small muted">
                    {t.length} steps{typeof t.true_return === "number" ? ` · R_true ${fmtNum(t.true_return)}` : ""}
                  </span>
                  {tm.main && (
                    <span className="small muted" data-testid="trajectory-metric">
                      {tm.main}
                    </span>
                  )}
                </span>
                {n > 0 && (
                  <span className="badge attention" title={`${n} mark${n === 1 ? "" : "s"} on this trajectory`}>
                    {n}
                  </span>
                )}
              </button>
            </li>
          );
        })}
      </ol>
    </aside>
  );
}
