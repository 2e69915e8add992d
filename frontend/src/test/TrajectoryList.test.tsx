import { render, screen } from "@testing-library/react";
import { describe, expect, it, vi } from "vitest";
import { TrajectoryList } from "../components/TrajectoryList";
import { makeTrajectory } from "./fixtures";

describe("TrajectoryList", () => {
  it("tells trajectories apart by their task metric in words, the environment's main one first", () => {
    const a = { ...makeTrajectory(1, 0, 51), metrics: { goal: 0, turns: 40, steps: 51 } };
    const b = { ...makeTrajectory(2, 1, 51), metrics: { goal: 0, turns: 2, steps: 51 } };
    render(<TrajectoryList trajectories={[a, b]} active={0} marks={[]} onPick={vi.fn()} primaryMetric="turns" />);
    const shown = screen.getAllByTestId("trajectory-metric").map((e) => e.textContent);
    expect(shown).toEqual(["Turns 40", "Turns 2"]);
    expect(screen.getByTestId("traj-0").getAttribute("title")).toContain("Goal reached (share of episodes; higher is better): 0");
  });
});
