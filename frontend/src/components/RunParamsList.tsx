import type { EnvInfo, RunParams } from "../api/types";
import { showValue } from "./NewRunForm";

/** Every parameter the run trains with (as the server resolved them), each with what it does, and
 * marked where it differs from the environment's default. */
export function RunParamsList({ params, env }: { params: RunParams; env?: EnvInfo }) {
  const info = new Map((env?.params ?? []).map((p) => [p.name, p]));
  const entries = Object.entries(params).filter(([name]) => name !== "env");
  return (
    <details className="run-params" data-testid="run-params">
      <summary>Parameters</summary>
      <dl className="params-list mono small">
        {entries.map(([name, value]) => {
          const p = info.get(name);
          const changed = p !== undefined && JSON.stringify(p.default) !== JSON.stringify(value);
          return (
            <div key={name} className={"param" + (changed ? " changed" : "")} title={p?.description ?? ""}>
              <dt>{name}</dt>
              <dd>
                {showValue(value)}
                {changed && <span className="muted"> (default {showValue(p.default)})</span>}
              </dd>
            </div>
          );
        })}
      </dl>
    </details>
  );
}
