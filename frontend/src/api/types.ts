// Domain types the UI works with. They mirror DESIGN §6 and the store models; `api/client.ts`
// maps the generated OpenAPI types (schema.d.ts) onto these, tolerating optional fields.

export type ExplanationKind = "feature" | "action" | "rule";

export interface FeatureInfo {
  name: string;
  low: number;
  high: number;
  kind: "discrete" | "continuous";
  description?: string;
}

export interface EnvDefaults {
  k: number;
  n: number;
  m: number;
  l: number;
  p: number;
  lmbda: number;
  lambdas_tried?: number[];
  lambdas?: number[];
  [key: string]: unknown;
}

export interface EnvInfo {
  name: string;
  title: string;
  description?: string;
  features: FeatureInfo[];
  actions: string[];
  defaults: EnvDefaults;
  explanation_kinds: ExplanationKind[];
  has_true_reward?: boolean;
  primary_metric?: string | null;
  has_simulated_user?: boolean;
  simulated_user_description?: string;
  renderer?: string;
}

export type RunStatus = "queued" | "running" | "awaiting_feedback" | "stopped" | "done" | "failed";
export type IterationStatus = "training" | "awaiting_feedback" | "shaping" | "done" | "failed";

export interface Run {
  id: number;
  name?: string;
  env: string;
  k: number;
  n: number;
  m: number;
  l: number;
  p: number;
  lmbda: number;
  seed: number;
  auto: boolean;
  status: RunStatus;
  current_iteration: number;
  progress?: number | null;
  error?: string | null;
  created_at?: string;
  updated_at?: string;
  baselines?: Record<string, Record<string, number>> | null;
}

export interface NewRun {
  env: string;
  name?: string;
  k: number;
  n: number;
  m: number;
  l: number;
  p: number;
  lmbda: number;
  seed: number;
  auto: boolean;
  evaluate_baselines: boolean;
}

export interface Iteration {
  index: number;
  status: IterationStatus;
  progress: number;
  steps_done?: number;
  metrics: Record<string, unknown>;
  timings?: Record<string, unknown>;
  marks_count?: number;
  submitted_at?: string | null;
  last_error?: string | null;
}

export interface Step {
  features: Record<string, number>;
  action: number;
  action_name?: string;
  env_reward: number;
  true_reward?: number | null;
  train_reward?: number | null;
  shaping?: number | null;
  frame?: Record<string, unknown> | null;
}

export interface Trajectory {
  id: number;
  rank: number;
  env_return: number;
  true_return?: number | null;
  train_return?: number;
  length: number;
  steps: Step[];
  final?: { features?: Record<string, number>; frame?: Record<string, unknown> | null } | null;
  metrics?: Record<string, unknown>;
}

export type Explanation =
  | { kind: "feature"; features: string[] }
  | { kind: "action" }
  | { kind: "rule"; rule: string };

export interface Mark {
  id: number;
  trajectory_id: number;
  start_step: number;
  end_step: number;
  explanation: Explanation;
  created_at?: string;
}

export interface NewMark {
  trajectory_id: number;
  start_step: number;
  end_step: number;
  explanation: Explanation;
}

export interface RuleError {
  message: string;
  line?: number | null;
  column?: number | null;
  pos?: number | null;
}

export interface RuleValidation {
  valid: boolean;
  error?: RuleError | null;
  matching_steps?: number[] | null;
}

export interface RunEvent {
  type: string;
  data: Record<string, unknown>;
}
