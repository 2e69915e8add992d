import type { EnvInfo, Iteration, Run, Trajectory } from "../api/types";

export const gridEnv: EnvInfo = {
  name: "gridworld",
  title: "GridWorld",
  description: "5×5 grid",
  features: [
    { name: "agent_x", low: 0, high: 4, kind: "discrete" },
    { name: "agent_y", low: 0, high: 4, kind: "discrete" },
    { name: "goal_x", low: 0, high: 4, kind: "discrete" },
    { name: "goal_y", low: 0, high: 4, kind: "discrete" },
    { name: "orient", low: 0, high: 3, kind: "discrete" },
  ],
  actions: ["forward", "turn"],
  defaults: { k: 20000, n: 50, m: 10, l: 5, p: 10000, lmbda: 0.1, lambdas_tried: [0.01, 0.05, 0.1, 0.2] },
  explanation_kinds: ["feature", "action", "rule"],
  has_true_reward: true,
  primary_metric: "goal",
  renderer: "gridworld",
};

export function makeTrajectory(id: number, rank: number, length: number): Trajectory {
  return {
    id,
    rank,
    env_return: -length,
    true_return: -length - 2,
    train_return: -length,
    length,
    steps: Array.from({ length }, (_, i) => ({
      features: { agent_x: i % 5, agent_y: 1, goal_x: 4, goal_y: 4, orient: i % 4 },
      action: i % 2,
      action_name: i % 2 ? "turn" : "forward",
      env_reward: i % 2 ? 0 : -1,
      true_reward: -1,
      train_reward: -1,
      shaping: null,
      frame: { size: 5, agent: [i % 5, 1], goal: [4, 4], orient: i % 4 },
    })),
    final: null,
  };
}

export const run: Run = {
  id: 7,
  name: "test run",
  env: "gridworld",
  k: 200,
  n: 3,
  m: 2,
  l: 5,
  p: 100,
  lmbda: 0.1,
  seed: 0,
  auto: false,
  status: "awaiting_feedback",
  current_iteration: 1,
};

export const iteration: Iteration = { index: 1, status: "awaiting_feedback", progress: 1, metrics: {} };
