import { describe, expect, it } from "vitest";
import { metricName, metricTitle } from "../lib/metricNames";

describe("metric names", () => {
  it("reads the envs' metric keys with unit and direction", () => {
    expect(metricTitle("frequent_orders")).toBe("Days with frequent orders (> 5 in the last 7) (days per episode; lower is better)");
    expect(metricTitle("FREQUENT_ORDERS")).toBe(metricTitle("frequent_orders"));
    expect(metricTitle("goal")).toBe("Goal reached (share of episodes; higher is better)");
    expect(metricName("mean_speed")).toEqual({ label: "Mean speed", unit: "m/s", better: "higher" });
    expect(metricTitle("some_new_key")).toBe("Some new key");
  });
});
