import type { Mark, Trajectory } from "../api/types";
import { fmtNum } from "../lib/format";

export interface TrajectoryListProps {
  trajectories: Trajectory[];
  active: number;
  marks: Mark[];
  onPick: (i: number) => void;
}

/** The m ranked trajectories of the iteration; a click picks one (Enter on a focused one adds the mark instead). */
export function TrajectoryList({ trajectories, active, marks, onPick }: TrajectoryListProps) {
  return (
    <aside className="card traj-list" aria-label="Trajectories">
      <h3>Trajectories</h3>
      <ol>
        {trajectories.map((t, i) => {
          const n = marks.filter((m) => m.trajectory_id === t.id).length;
          return (
            <li key={t.id}>
              <button
                type="button"
                className={"traj-item" + (i === active ? " active" : "")}
                onClick={() => onPick(i)}
                aria-pressed={i === active}
                data-review-keys="true"
                data-testid={`traj-${i}`}
              >
                <span className="traj-rank">#{t.rank + 1}</span>
                <span className="traj-meta">
                  <span className="mono small">R_env {fmtNum(t.env_return)}</span>
                  <span className="mono small muted">
                    {t.length} steps{typeof t.true_return === "number" ? ` · R_true ${fmtNum(t.true_return)}` : ""}
                  </span>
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
