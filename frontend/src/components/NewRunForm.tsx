import { useEffect, useState } from "react";
import type { EnvInfo, EnvSpeed, NewRun, ParamInfo, Run } from "../api/types";
import { errorText } from "../api/errors";
import { estimateRun, fmtDuration } from "../lib/estimate";
import { ErrorNote } from "./StatusBadge";

type Field = "k" | "n" | "m" | "l" | "p" | "lmbda" | "seed";
type Values = Record<Field, string> & {
  env: string;
  name: string;
  auto: boolean;
  user: string;
  baselines: boolean;
  /** the Advanced section's entries as typed, by parameter name ("" or absent: the environment's default) */
  adv: Record<string, string>;
};

const FIELDS: { key: Field; label: string; help: string; int: boolean; min: number; max?: number }[] = [
  { key: "lmbda", label: "λ (shaping weight)", help: "r = R_env + λ·R_s", int: false, min: 0, max: 1000 },
  { key: "k", label: "k (steps per iteration)", help: "DQN steps trained between feedback rounds", int: true, min: 1, max: 10_000_000 },
  { key: "n", label: "n (iterations)", help: "feedback rounds at most", int: true, min: 1, max: 1000 },
  { key: "m", label: "m (trajectories shown)", help: "top-m trajectories to review", int: true, min: 1, max: 100 },
  { key: "l", label: "l (max marked steps)", help: "longest range a mark can span", int: true, min: 1, max: 100 },
  { key: "p", label: "p (augmented copies)", help: "similar trajectories per mark", int: true, min: 1, max: 1_000_000 },
  { key: "seed", label: "seed", help: "random seed", int: true, min: 0, max: 2 ** 31 - 1 },
];

// Parameters with their own control above; objects (dqn, env_kwargs) have none in the form.
const OWN_CONTROL = new Set<string>(["k", "n", "m", "l", "p", "lmbda", "seed", "simulated_user"]);

/** The Advanced section: every other parameter GET /envs describes, in the order the API gives them. */
export function advancedParams(env: EnvInfo | undefined): ParamInfo[] {
  return (env?.params ?? []).filter((p) => !OWN_CONTROL.has(p.name) && p.kind !== "object" && p.kind !== "string");
}

export function showValue(v: unknown): string {
  if (typeof v === "boolean") return v ? "on" : "off";
  if (v === null || v === undefined) return "—";
  return typeof v === "object" ? JSON.stringify(v) : String(v);
}

/** An Advanced entry as sent: undefined when left at the environment's default. */
function advancedValue(p: ParamInfo, raw: string | undefined): unknown {
  if (raw === undefined || raw === "") return undefined;
  if (p.kind === "boolean") return raw === "true";
  if (p.kind === "integer" || p.kind === "number") return Number(raw);
  return raw;
}

function advancedError(p: ParamInfo, raw: string | undefined): string | undefined {
  if (raw === undefined || raw.trim() === "" || (p.kind !== "integer" && p.kind !== "number")) return undefined;
  const x = Number(raw.trim());
  if (!Number.isFinite(x)) return "Enter a number.";
  if (p.kind === "integer" && !Number.isInteger(x)) return "Enter a whole number.";
  if (typeof p.minimum === "number" && x < p.minimum) return `At least ${p.minimum}.`;
  if (typeof p.maximum === "number" && x > p.maximum) return `At most ${p.maximum.toLocaleString("en-US")}.`;
  return undefined;
}

export function defaultsFor(env: EnvInfo | undefined, prev?: Values): Values {
  const d = env?.defaults;
  const s = (v: unknown, fallback: string) => (typeof v === "number" ? String(v) : fallback);
  return {
    env: env?.name ?? "",
    name: prev?.name ?? "",
    auto: false,
    user: "default",
    baselines: prev?.baselines ?? false,
    k: s(d?.k, "10000"),
    n: s(d?.n, "10"),
    m: s(d?.m, "10"),
    l: s(d?.l, "5"),
    p: s(d?.p, "10000"),
    lmbda: s(d?.lmbda, "0.1"),
    seed: prev?.seed ?? "0",
    adv: {}, // another environment's defaults differ: start from this one's
  };
}

export function validateRun(v: Values, env?: EnvInfo): Partial<Record<string, string>> {
  const errs: Partial<Record<string, string>> = {};
  for (const p of advancedParams(env)) {
    const err = advancedError(p, v.adv[p.name]);
    if (err) errs[p.name] = err;
  }
  if (!v.env) errs.env = "Choose an environment.";
  for (const f of FIELDS) {
    const raw = v[f.key].trim();
    if (raw === "") {
      errs[f.key] = "Required.";
      continue;
    }
    const x = Number(raw);
    if (!Number.isFinite(x)) errs[f.key] = "Enter a number.";
    else if (f.int && !Number.isInteger(x)) errs[f.key] = "Enter a whole number.";
    else if (x < f.min) errs[f.key] = `At least ${f.min}.`;
    else if (f.max !== undefined && x > f.max) errs[f.key] = `At most ${f.max.toLocaleString("en-US")}.`;
  }
  return errs;
}

export function toNewRun(v: Values, env?: EnvInfo): NewRun {
  const advanced: Record<string, unknown> = {};
  for (const p of advancedParams(env)) {
    const x = advancedValue(p, v.adv[p.name]);
    if (x !== undefined) advanced[p.name] = x;
  }
  return {
    ...(advanced as Partial<NewRun>),
    env: v.env as NewRun["env"], // one of GET /envs (the schema's enum names the built-in ones)
    ...(v.name.trim() ? { name: v.name.trim() } : {}),
    k: Number(v.k),
    n: Number(v.n),
    m: Number(v.m),
    l: Number(v.l),
    p: Number(v.p),
    lmbda: Number(v.lmbda),
    seed: Number(v.seed),
    auto: v.auto,
    simulated_user: (v.auto ? v.user : "default") as NewRun["simulated_user"], // one of the env's users (GET /envs)
    evaluate_baselines: v.baselines,
  };
}

export interface NewRunFormProps {
  envs: EnvInfo[];
  onCreate: (r: NewRun) => Promise<Run>;
  onCreated: (r: Run) => void;
  /** what this machine's workers measured for an environment (for the estimate of a run's time) */
  speedOf?: (env: string) => Promise<EnvSpeed>;
  onCancel?: () => void;
}

/** Start a run: each environment's defaults from GET /envs, checked before anything is sent. */
export function NewRunForm({ envs, onCreate, onCreated, onCancel, speedOf }: NewRunFormProps) {
  const [values, setValues] = useState<Values>(() => defaultsFor(envs[0]));
  const [touched, setTouched] = useState(false);
  const [busy, setBusy] = useState(false);
  const [error, setError] = useState<string | null>(null);
  useEffect(() => {
    if (!values.env && envs[0]) setValues(defaultsFor(envs[0], values));
    // eslint-disable-next-line react-hooks/exhaustive-deps
  }, [envs]);

  const [speed, setSpeed] = useState<EnvSpeed | null>(null);
  useEffect(() => {
    setSpeed(null);
    if (!speedOf || !values.env) return;
    let gone = false;
    speedOf(values.env).then((s) => !gone && setSpeed(s), () => {});
    return () => {
      gone = true;
    };
  }, [speedOf, values.env]);

  const env = envs.find((e) => e.name === values.env);
  const errs = validateRun(values, env);
  const estimate = estimateRun(speed, Number(values.k), Number(values.n), values.baselines);
  const advanced = advancedParams(env);
  const ok = Object.keys(errs).length === 0;
  const canAuto = env?.has_simulated_user !== false;
  const users = env?.simulated_users ?? [];
  const lambdas = ((env?.defaults.lambdas ?? env?.defaults.lambdas_tried ?? []) as unknown[]).filter((x): x is number => typeof x === "number");

  const set = (k: keyof Values, v: string | boolean) => setValues((s) => ({ ...s, [k]: v }));
  const setAdv = (name: string, v: string) => setValues((s) => ({ ...s, adv: { ...s.adv, [name]: v } }));
  const pickEnv = (name: string) => setValues((s) => defaultsFor(envs.find((e) => e.name === name), s));

  const submit = async (e: React.FormEvent) => {
    e.preventDefault();
    setTouched(true);
    if (!ok || busy) return;
    setBusy(true);
    setError(null);
    try {
      const run = await onCreate(toNewRun(values, env));
      onCreated(run);
    } catch (err) {
      setError(errorText(err)); // values are kept as typed
    } finally {
      setBusy(false);
    }
  };

  return (
    <form className="card form" onSubmit={submit} noValidate aria-label="New run">
      <div className="card-head">
        <h2>New run</h2>
        {onCancel && (
          <button type="button" className="btn ghost" onClick={onCancel}>
            Cancel
          </button>
        )}
      </div>
      <div className="env-pick" role="radiogroup" aria-label="Environment">
        {envs.map((e) => (
          <label key={e.name} className={"env-card" + (values.env === e.name ? " active" : "")}>
            <input type="radio" name="env" value={e.name} checked={values.env === e.name} onChange={() => pickEnv(e.name)} />
            <b>{e.title || e.name}</b>
            <span className="muted small">{e.description ?? ""}</span>
            <span className="muted small mono">
              {e.features.length} features · {e.actions.length} actions
            </span>
          </label>
        ))}
        {envs.length === 0 && <p className="muted">Loading environments…</p>}
      </div>
      {touched && errs.env && <p className="field-error">{errs.env}</p>}
      <label className="field">
        <span>Name (optional)</span>
        <input className="input" value={values.name} maxLength={200} onChange={(e) => set("name", e.target.value)} placeholder={env ? `${env.title || env.name} run` : ""} />
      </label>
      <div className="grid-fields">
        {FIELDS.map((f) => {
          const err = (touched || values[f.key] !== defaultsFor(env)[f.key]) && errs[f.key];
          return (
            <label key={f.key} className={"field" + (err ? " has-error" : "")}>
              <span>{f.label}</span>
              <input
                className="input mono"
                name={f.key}
                inputMode={f.int ? "numeric" : "decimal"}
                value={values[f.key]}
                aria-invalid={!!err}
                onChange={(e) => set(f.key, e.target.value)}
              />
              {err ? <small className="field-error">{err}</small> : <small className="muted">{f.help}</small>}
            </label>
          );
        })}
      </div>
      {lambdas.length > 0 && (
        <p className="muted small">
          λ values tried in the paper for this environment:{" "}
          {lambdas.map((x) => (
            <button type="button" key={x} className="chip" onClick={() => set("lmbda", String(x))}>
              {x}
            </button>
          ))}
        </p>
      )}
      <fieldset className="field">
        <legend>Feedback from</legend>
        <div className="segmented">
          <label className={"seg" + (!values.auto ? " active" : "")}>
            <input type="radio" name="auto" checked={!values.auto} onChange={() => set("auto", false)} /> Me (review in the browser)
          </label>
          <label className={"seg" + (values.auto ? " active" : "") + (!canAuto ? " disabled" : "")}>
            <input type="radio" name="auto" checked={values.auto} disabled={!canAuto} onChange={() => set("auto", true)} /> Simulated user
          </label>
        </div>
        {values.auto && users.length > 1 ? (
          <label className="field">
            <span>Which simulated user</span>
            <select className="input" value={values.user} onChange={(e) => set("user", e.target.value)}>
              {users.map((u) => (
                <option key={u.name} value={u.name}>
                  {u.name}
                </option>
              ))}
            </select>
            <small className="muted">{users.find((u) => u.name === values.user)?.description}</small>
          </label>
        ) : values.auto ? (
          env?.simulated_user_description && <small className="muted">{env.simulated_user_description}</small>
        ) : (
          <small className="muted" data-testid="feedback-help">You review each iteration in the browser: mark the steps you do not want, explain why, then submit.</small>
        )}
      </fieldset>
      {advanced.length > 0 && (
        <details className="advanced" data-testid="advanced-params" open={advanced.some((p) => !!errs[p.name] && touched)}>
          <summary>Advanced</summary>
          <p className="muted small">Left empty, each takes this environment's default (shown beside it).</p>
          <div className="grid-fields">
            {advanced.map((p) => {
              const raw = values.adv[p.name] ?? "";
              const err = (touched || raw !== "") && errs[p.name];
              const label = `${p.name} (default: ${showValue(p.default)})`;
              return (
                <label key={p.name} className={"field" + (err ? " has-error" : "")}>
                  <span>{label}</span>
                  {p.kind === "integer" || p.kind === "number" ? (
                    <input
                      className="input mono"
                      name={p.name}
                      inputMode={p.kind === "integer" ? "numeric" : "decimal"}
                      value={raw}
                      placeholder={showValue(p.default)}
                      aria-invalid={!!err}
                      onChange={(e) => setAdv(p.name, e.target.value)}
                    />
                  ) : (
                    <select className="input" name={p.name} value={raw} onChange={(e) => setAdv(p.name, e.target.value)}>
                      <option value="">default ({showValue(p.default)})</option>
                      {(p.kind === "boolean" ? ["true", "false"] : p.choices ?? []).map((c) => (
                        <option key={c} value={c}>
                          {p.kind === "boolean" ? (c === "true" ? "on" : "off") : c}
                        </option>
                      ))}
                    </select>
                  )}
                  {err ? <small className="field-error">{err}</small> : <small className="muted">{p.description}</small>}
                </label>
              );
            })}
          </div>
        </details>
      )}
      <label className="check-line">
        <input type="checkbox" checked={values.baselines} onChange={(e) => set("baselines", e.target.checked)} />
        Also train the M_env and M_true baselines (k·n steps each) for reference lines in the charts
      </label>
      {speed && (
        <p className="small" data-testid="run-estimate">
          {estimate !== null ? (
            <>
              ≈ {fmtDuration(estimate)} for k × n = {values.k} × {values.n} training steps on this machine{" "}
              <span className="muted">
                ({Math.round(speed.steps_per_s ?? 0).toLocaleString("en-US")} steps/s measured on its last {speed.chunks} chunk{speed.chunks === 1 ? "" : "s"} of this environment, plus summary, evaluation and refits; your review time not included)
              </span>
            </>
          ) : (
            <span className="muted">No estimate yet: this machine has not finished a chunk of this environment.</span>
          )}
        </p>
      )}
      <ErrorNote error={error} onDismiss={() => setError(null)} />
      <div className="form-actions">
        <button type="submit" className="btn primary" disabled={busy || (touched && !ok)}>
          {busy ? "Starting…" : "Start run"}
        </button>
        {touched && !ok && <span className="field-error">Fix the highlighted fields.</span>}
      </div>
    </form>
  );
}
