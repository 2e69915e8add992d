import { Bar, BarChart, CartesianGrid, Legend, Line, LineChart, ReferenceLine, ResponsiveContainer, Tooltip, XAxis, YAxis } from "recharts";
import type { ConvergenceRow, Reference } from "../lib/metrics";
import { metricName as readableMetric, metricTitle } from "../lib/metricNames";

const REF_COLORS: Record<string, string> = { M_env: "#64748b", M_true: "#16a34a" };

export function Panel({ title, children, empty }: { title: string; children: React.ReactElement; empty?: boolean }) {
  return (
    <div className="chart-panel">
      <h4>{title}</h4>
      {empty ? (
        <div className="chart-empty muted">No values yet: they appear after the first evaluated iteration.</div>
      ) : (
        <div style={{ width: "100%", height: 200 }}>
          <ResponsiveContainer>{children}</ResponsiveContainer>
        </div>
      )}
    </div>
  );
}

/** Per iteration: return on R_env and R_true, the task metric and the marks given, with M_env/M_true lines. */
export function ConvergenceChart({ rows, refs, metricName, hasTrue }: { rows: ConvergenceRow[]; refs: Reference[]; metricName?: string | null; hasTrue: boolean }) {
  const anyEnv = rows.some((r) => r.env !== null);
  const anyTrue = rows.some((r) => r.true !== null);
  const anyMetric = rows.some((r) => r.metric !== null);
  const margin = { top: 8, right: 16, bottom: 0, left: -8 };
  return (
    <div className="charts" data-testid="convergence-chart">
      <Panel title={hasTrue ? "Return per iteration, R_env and R_true (per episode; higher is better)" : "Return per iteration, R_env (per episode; higher is better)"} empty={!anyEnv && !anyTrue}>
        <LineChart data={rows} margin={margin}>
          <CartesianGrid stroke="var(--line)" vertical={false} />
          <XAxis dataKey="iteration" tick={{ fontSize: 11 }} allowDecimals={false} />
          <YAxis tick={{ fontSize: 11 }} domain={["auto", "auto"]} />
          <Tooltip />
          <Legend wrapperStyle={{ fontSize: 12 }} />
          <Line dataKey="env" name="R_env" stroke="var(--accent)" strokeWidth={2} dot={{ r: 3 }} connectNulls isAnimationActive={false} />
          {hasTrue && <Line dataKey="true" name="R_true" stroke="#16a34a" strokeWidth={2} dot={{ r: 3 }} connectNulls isAnimationActive={false} />}
          {refs.flatMap((r) => [
            r.true !== null && hasTrue ? (
              <ReferenceLine key={r.label + "t"} y={r.true} stroke={REF_COLORS[r.label] ?? "#888"} strokeDasharray="5 4" label={{ value: `${r.label} (R_true)`, fontSize: 10, position: "insideTopRight" }} />
            ) : null,
            r.env !== null && !hasTrue ? (
              <ReferenceLine key={r.label + "e"} y={r.env} stroke={REF_COLORS[r.label] ?? "#888"} strokeDasharray="5 4" label={{ value: `${r.label} (R_env)`, fontSize: 10, position: "insideTopRight" }} />
            ) : null,
          ])}
        </LineChart>
      </Panel>
      {metricName && (
        <Panel title={`Task metric: ${metricTitle(metricName)}`} empty={!anyMetric}>
          <LineChart data={rows} margin={margin}>
            <CartesianGrid stroke="var(--line)" vertical={false} />
            <XAxis dataKey="iteration" tick={{ fontSize: 11 }} allowDecimals={false} />
            <YAxis tick={{ fontSize: 11 }} domain={["auto", "auto"]} />
            <Tooltip />
            <Line dataKey="metric" name={readableMetric(metricName).label} stroke="var(--warn)" strokeWidth={2} dot={{ r: 3 }} connectNulls isAnimationActive={false} />
            {refs.map((r) =>
              r.metric !== null ? (
                <ReferenceLine key={r.label} y={r.metric} stroke={REF_COLORS[r.label] ?? "#888"} strokeDasharray="5 4" label={{ value: r.label, fontSize: 10, position: "insideTopRight" }} />
              ) : null,
            )}
          </LineChart>
        </Panel>
      )}
      <Panel title="Marks given per iteration" empty={rows.length === 0}>
        <BarChart data={rows} margin={margin}>
          <CartesianGrid stroke="var(--line)" vertical={false} />
          <XAxis dataKey="iteration" tick={{ fontSize: 11 }} allowDecimals={false} />
          <YAxis tick={{ fontSize: 11 }} allowDecimals={false} />
          <Tooltip />
          <Bar dataKey="marks" name="marks" fill="var(--accent-soft-strong)" isAnimationActive={false} />
        </BarChart>
      </Panel>
    </div>
  );
}
