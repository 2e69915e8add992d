import type { FeatureInfo } from "../api/types";

export function fmt(v: unknown, digits = 3): string {
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(digits);
  if (v === null || v === undefined) return "–";
  return String(v);
}

/** The generic player: the feature vector of the current state. */
export function FeatureTable({ features, values, prev }: { features: FeatureInfo[]; values: Record<string, number>; prev?: Record<string, number> }) {
  return (
    <table className="table compact" data-testid="feature-table">
      <thead>
        <tr>
          <th>feature</th>
          <th className="num">value</th>
          <th className="num">Δ</th>
        </tr>
      </thead>
      <tbody>
        {features.map((f) => {
          const v = values[f.name];
          const d = prev && typeof prev[f.name] === "number" && typeof v === "number" ? v - prev[f.name] : null;
          return (
            <tr key={f.name}>
              <td className="mono" title={f.description}>{f.name}</td>
              <td className="num mono">{fmt(v)}</td>
              <td className={"num mono" + (d ? " changed" : "")}>{d === null ? "" : fmt(d)}</td>
            </tr>
          );
        })}
      </tbody>
    </table>
  );
}
