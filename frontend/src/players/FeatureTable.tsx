import type { FeatureInfo, Step } from "../api/types";

export function fmt(v: unknown, digits = 3): string {
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(digits);
  if (v === null || v === undefined) return "–";
  return String(v);
}

/** The generic player: the feature vector of the current state. */
export function FeatureTable({ features, values, prev }: { features: FeatureInfo[]; values: Step["features"]; prev?: Step["features"] }) {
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
          const p = prev?.[f.name];
          const d = typeof p === "number" && typeof v === "number" ? v - p : null; // a NaN is sent as null: no Δ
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
