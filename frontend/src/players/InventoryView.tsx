import { Bar, CartesianGrid, ComposedChart, Legend, Line, ReferenceLine, ResponsiveContainer, Tooltip, XAxis, YAxis } from "recharts";
import type { Step } from "../api/types";

type Frame = Record<string, unknown>;
const num = (v: unknown): number | null => (typeof v === "number" && Number.isFinite(v) ? v : null);

/** Stock, demand and orders over the days of one trajectory, with the current step marked (day = step, numbered from 0 like the timeline). */
export function InventoryView({ steps, finalFrame, current, actions }: { steps: Step[]; finalFrame?: Frame | null; current: number; actions: string[] }) {
  // step i's frame is the state before action i; the next frame says what that day's order led to.
  const frames: Frame[] = [...steps.map((s) => (s.frame ?? {}) as Frame), (finalFrame ?? {}) as Frame];
  const rows = steps.map((s, i) => {
    const after = frames[i + 1] ?? {};
    const before = frames[i] ?? {};
    return {
      step: i,
      stock: num(before.stock) ?? num(s.features.stock),
      bought: num(after.bought) ?? (actions[s.action] ? Number.parseFloat(actions[s.action]) || s.action * 10 : s.action * 10),
      demand: num(after.demand),
      sold: num(after.sold),
    };
  });
  const cur = rows[Math.min(current, rows.length - 1)];
  const maxStock = num(frames[0]?.max_stock) ?? 50;
  return (
    <div className="inventory-view" data-testid="inventory-view">
      <div className="inv-cards">
        <div className="stat"><span>Step (day)</span><b>{cur ? cur.step : "–"}</b></div>
        <div className="stat"><span>Stock</span><b>{cur?.stock ?? "–"}</b><small>/ {maxStock}</small></div>
        <div className="stat"><span>Ordered</span><b>{cur?.bought ?? "–"}</b></div>
        <div className="stat"><span>Demand</span><b>{cur?.demand ?? "–"}</b></div>
        <div className="stat"><span>Sold</span><b>{cur?.sold ?? "–"}</b></div>
      </div>
      <div style={{ width: "100%", height: 220 }}>
        <ResponsiveContainer>
          <ComposedChart data={rows} margin={{ top: 8, right: 12, bottom: 0, left: -12 }}>
            <CartesianGrid stroke="var(--line)" vertical={false} />
            <XAxis dataKey="step" tick={{ fontSize: 11 }} label={{ value: "step", position: "insideBottomRight", offset: -2, fontSize: 10 }} />
            <YAxis tick={{ fontSize: 11 }} domain={[0, Math.max(maxStock, 10)]} />
            <Tooltip />
            <Legend wrapperStyle={{ fontSize: 12 }} />
            <Bar dataKey="bought" name="ordered" fill="var(--accent-soft-strong)" isAnimationActive={false} />
            <Line dataKey="stock" name="stock" stroke="var(--accent)" strokeWidth={2} dot={false} isAnimationActive={false} />
            <Line dataKey="demand" name="demand" stroke="var(--warn)" strokeWidth={2} dot={{ r: 2 }} isAnimationActive={false} />
            {cur && <ReferenceLine x={cur.step} stroke="var(--text)" strokeDasharray="3 3" />}
          </ComposedChart>
        </ResponsiveContainer>
      </div>
    </div>
  );
}
