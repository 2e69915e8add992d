// Readable names of the task metrics the environments report (iteration metrics, evaluation):
// what it is, its unit, and which direction is better. Unknown keys are shown de-snake-cased.

export interface MetricName {
  label: string;
  unit?: string;
  better?: "higher" | "lower";
}

const KNOWN: Record<string, MetricName> = {
  goal: { label: "Goal reached", unit: "share of episodes", better: "higher" },
  steps: { label: "Episode length", unit: "steps", better: "lower" },
  turns: { label: "Turns", unit: "per episode", better: "lower" },
  lane_changes_per_window: { label: "Lane changes per 5-step window", unit: "mean", better: "lower" },
  lane_changes: { label: "Lane changes", unit: "per episode", better: "lower" },
  collision: { label: "Collisions", unit: "share of episodes", better: "lower" },
  mean_speed: { label: "Mean speed", unit: "m/s", better: "higher" },
  frequent_orders: { label: "Days with frequent orders (> 5 in the last 7)", unit: "days per episode", better: "lower" },
  orders: { label: "Days with an order", unit: "per episode", better: "lower" },
  sold: { label: "Items sold", unit: "per episode", better: "higher" },
  bought: { label: "Items bought", unit: "per episode" },
  unmet: { label: "Unmet demand", unit: "items per episode", better: "lower" },
  return: { label: "Return", unit: "per episode", better: "higher" },
};

export function metricName(key: string): MetricName {
  const full = key.toLowerCase();
  if (KNOWN[full]) return KNOWN[full];
  const k = full.replace(/^mean_/, "");
  if (KNOWN[k]) return KNOWN[k];
  const words = k.replace(/[_.]+/g, " ").trim();
  return { label: words ? words[0].toUpperCase() + words.slice(1) : key };
}

/** "Goal reached (share of episodes; higher is better)" */
export function metricTitle(key: string): string {
  const m = metricName(key);
  const extra = [m.unit, m.better ? `${m.better} is better` : null].filter(Boolean).join("; ");
  return extra ? `${m.label} (${extra})` : m.label;
}
