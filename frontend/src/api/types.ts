// Domain types the UI works with. Wherever the API has a shape for it, the type *is* the generated
// OpenAPI type (schema.d.ts, `npm run gen:api`), so an API change shows up as a TypeScript error;
// only UI-side refinements (typed env defaults, parsed explanations, rule errors, SSE events) and
// fields the API does not send are written here.
import type { components } from "./schema";

type S = components["schemas"];

export type FeatureInfo = S["FeatureOut"];
export type Step = S["StepOut"];
export type Trajectory = S["TrajectoryOut"];
export type NewMark = S["MarkIn"];
export type MarkPatch = S["MarkPatch"];
export type RuleValidateIn = S["RuleValidateIn"];
export type Artifact = S["ArtifactOut"];
export type MarkPreview = S["MarkPreviewOut"];
export type PreviewWindow = S["PreviewWindow"];
export type BranchFamily = S["BranchFamily"];
export type RevertResult = S["RevertOut"];
export type Activity = S["ActivityOut"];
export type EnvSpeed = S["EnvSpeedOut"];

/** What a mark explains: the API's tagged union of explanation bodies. */
export type Explanation = S["MarkIn"]["explanation"];
export type ExplanationKind = S["EnvOut"]["explanation_kinds"][number];

export type RunStatus = S["RunOut"]["status"];
export type IterationStatus = S["IterationOut"]["status"];

/** An environment's default hyperparameters: the API sends a free-form dict; these keys are the ones the UI reads. */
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

export type EnvInfo = Omit<S["EnvOut"], "defaults"> & { defaults: EnvDefaults };

/** A run as the API sends it, plus extras the UI shows when present (not in RunOut today). */
export type Run = S["RunOut"] & {
  progress?: number | null;
};

/** The new-run form's body: RunCreate, with the name optional (the client sends "" when absent); a run
 * parameter left out takes the environment's default (GET /envs gives it). */
export type NewRun = Omit<S["RunCreate"], "name"> & { name?: string };

/** One run parameter as GET /envs describes it (what it does, its kind and its default there). */
export type ParamInfo = S["ParamOut"];
/** A run's resolved parameters (RunOut.params). */
export type RunParams = S["RunParams"];

/** An iteration as the API sends it; `marks_count` is the UI's name for `n_marks`. */
export type Iteration = S["IterationOut"] & { marks_count: number };

/** A mark as the API sends it; its explanation is the tagged union (`kind`) defined once in the core. */
export type Mark = S["MarkOut"];

// UI-only: the rule check's answer reshaped for display (from RuleValidateOut's error + location).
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
  /** what a valid rule matches, in one plain sentence */
  description?: string | null;
}

// UI-only: one server-sent event on /runs/{id}/events (not described by the OpenAPI schema).
export interface RunEvent {
  type: string;
  data: Record<string, unknown>;
}
