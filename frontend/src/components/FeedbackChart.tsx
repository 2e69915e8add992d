import { CartesianGrid, Legend, Line, LineChart, ReferenceLine, Tooltip, XAxis, YAxis } from "recharts";
import type { IterationEffect } from "../lib/feedbackEffect";
import { Panel } from "./ConvergenceChart";

const fmt = (v: unknown) => (typeof v === "number" ? v.toFixed(3) : String(v));

/** Grid, axes, tooltip and legend of one panel (recharts wants them as direct children). */
const frame = () => [
  <CartesianGrid key="g" stroke="var(--line)" vertical={false} />,
  <XAxis key="x" dataKey="iteration" tick={{ fontSize: 11 }} allowDecimals={false} />,
  <YAxis key="y" tick={{ fontSize: 11 }} domain={["auto", "auto"]} tickFormatter={fmt} />,
  <Tooltip key="t" formatter={fmt} />,
  <Legend key="l" wrapperStyle={{ fontSize: 12 }} />,
];

/**
 * What the feedback did, per iteration with a refit: λ·R_s per marked step against per unmarked step
 * after the refit (the marked steps before it dashed), and the summary's shaped return before and after.
 */
export function FeedbackChart({ rows }: { rows: IterationEffect[] }) {
  const margin = { top: 8, right: 16, bottom: 0, left: -8 };
  const empty = rows.length === 0;
  return (
    <div className="charts" data-testid="feedback-chart" data-iterations={rows.length}>
      <Panel title="λ·R_s per step: marked vs unmarked (lower = more penalised)" empty={empty}>
        <LineChart data={rows} margin={margin}>
          {frame()}
          <ReferenceLine y={0} stroke="var(--line)" />
          <Line dataKey="markedAfter" name="marked steps, after the refit" stroke="#dc2626" strokeWidth={2} dot={{ r: 3 }} connectNulls isAnimationActive={false} />
          <Line dataKey="markedBefore" name="marked steps, before" stroke="#dc2626" strokeDasharray="4 3" dot={{ r: 2 }} connectNulls isAnimationActive={false} />
          <Line dataKey="unmarkedAfter" name="unmarked steps, after the refit" stroke="#64748b" strokeWidth={2} dot={{ r: 3 }} connectNulls isAnimationActive={false} />
        </LineChart>
      </Panel>
      <Panel title="Shaped return of the summary, R_env + λ·R_s (higher = better)" empty={empty}>
        <LineChart data={rows} margin={margin}>
          {frame()}
          <Line dataKey="shapedBefore" name="under the R_s it trained with" stroke="var(--accent)" strokeDasharray="4 3" dot={{ r: 2 }} connectNulls isAnimationActive={false} />
          <Line dataKey="shapedAfter" name="under the refitted R_s" stroke="var(--accent)" strokeWidth={2} dot={{ r: 3 }} connectNulls isAnimationActive={false} />
        </LineChart>
      </Panel>
    </div>
  );
}
