import type { EnvInfo, Iteration, Mark, NewMark, Run, Trajectory } from "../api/types";

// Full API shapes (the domain types are the generated OpenAPI ones), so a schema change breaks these too.
const T0 = "2026-01-01T00:00:00Z";

export const gridEnv: EnvInfo = {
  name: "gridworld",
  title: "GridWorld",
  description: "5×5 grid",
  features: [
    { name: "agent_x", low: 0, high: 4, kind: "discrete", description: "" },
    { name: "agent_y", low: 0, high: 4, kind: "discrete", description: "" },
    { name: "goal_x", low: 0, high: 4, kind: "discrete", description: "" },
    { name: "goal_y", low: 0, high: 4, kind: "discrete", description: "" },
    { name: "orient", low: 0, high: 3, kind: "discrete", description: "" },
  ],
  actions: ["forward", "turn"],
  defaults: { k: 20000, n: 50, m: 10, l: 5, p: 10000, lmbda: 0.1, lambdas_tried: [0.01, 0.05, 0.1, 0.2] },
  explanation_kinds: ["feature", "action", "rule"],
  has_true_reward: true,
  primary_metric: "goal",
  renderer: "gridworld",
  env_kwargs: {},
  has_simulated_user: true,
  simulated_user_description: "",
  simulated_users: [{ name: "default", description: "" }],
  // as GET /envs describes them (a few of them; the form shows what it gets)
  params: [
    { name: "k", kind: "integer", choices: null, minimum: 1, maximum: 10_000_000, description: "training steps per iteration", default: 20000 },
    { name: "dqn", kind: "object", choices: null, minimum: null, maximum: null, description: "DQN parameters overriding the defaults", default: {} },
    { name: "b0_windows", kind: "choice", choices: ["all", "full"], minimum: null, maximum: null, description: "B⁽⁰⁾ windows: every length or length l only", default: "full" },
    { name: "eval_episodes", kind: "integer", choices: null, minimum: 1, maximum: 100_000, description: "fixed-seed episodes of each iteration's evaluation", default: 100 },
    { name: "noise_std", kind: "number", choices: null, minimum: 0, maximum: 1000, description: "augmentation noise", default: 0.001 },
    { name: "relabel", kind: "boolean", choices: null, minimum: null, maximum: null, description: "recompute the stored shaped rewards when R_s changes", default: true },
  ],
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
      t: i,
      features: { agent_x: i % 5, agent_y: 1, goal_x: 4, goal_y: 4, orient: i % 4 },
      action: i % 2,
      action_name: i % 2 ? "turn" : "forward",
      env_reward: i % 2 ? 0 : -1,
      true_reward: -1,
      train_reward: -1,
      shaping: null,
      frame: { size: 5, agent: [i % 5, 1], goal: [4, 4], orient: i % 4 },
    })),
    metrics: {},
    final: { features: null, frame: null },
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
  simulated_user: "default",
  status: "awaiting_feedback",
  current_iteration: 1,
  env_kwargs: {},
  dqn: {},
  evaluate_baselines: false,
  params: {
    env: "gridworld", env_kwargs: {}, k: 200, n: 3, m: 2, l: 5, p: 100, lmbda: 0.1, seed: 0, dqn: {},
    simulated_user: "default", b0_episodes: 100, b0_policy: "random", b0_windows: "full", rule_scope: "marked",
    noise_std: 0.001, rs_fit: "incremental", rs_scale_inputs: true, relabel: true, summary_episodes: 50,
    deterministic_summary: true, eval_episodes: 100, n_envs: 1, rs_max_epochs: 20, rs_rehearsal: 1,
  },
  error: null,
  created_at: T0,
  updated_at: T0,
};

export const iteration: Iteration = {
  index: 1,
  status: "awaiting_feedback",
  progress: 1,
  steps_done: 200,
  metrics: {},
  timings: {},
  n_marks: 0,
  marks_count: 0,
  attempts: 1,
  last_error: null,
  submitted_at: null,
  created_at: T0,
  updated_at: T0,
};

/** A stored mark (MarkOut's fields) made from a new one. */
export const makeMark = (id: number, m: NewMark): Mark => ({
  id,
  iteration: 1,
  trajectory_rank: 0,
  author: null,
  created_at: T0,
  updated_at: T0,
  status: "pending",
  reason: null,
  ...m,
});
