import { api, getToken, setToken } from "./api/client";
import { ErrorNote } from "./components/StatusBadge";
import { lazy, Suspense } from "react";
import { RunsPage } from "./pages/RunsPage";
import { href, useRoute } from "./lib/router";
import { useAsync } from "./lib/useAsync";

// the dashboard and the review (with the charting library) load on first use
const RunDashboard = lazy(() => import("./pages/RunDashboard").then((m) => ({ default: m.RunDashboard })));
const ReviewPage = lazy(() => import("./pages/ReviewPage").then((m) => ({ default: m.ReviewPage })));

export function App() {
  const route = useRoute();
  const envs = useAsync(() => api.listEnvs(), []);
  const list = envs.data ?? [];
  return (
    <div className="app">
      <header className="topbar">
        <a className="brand" href={href.runs()}>
          <span className="logo" aria-hidden="true" />
          ITERS <span className="brand-light">Studio</span>
        </a>
        <nav>
          <a href={href.runs()} className={route.page === "runs" ? "active" : ""}>
            Runs
          </a>
          <a href={href.newRun()} className={route.page === "new" ? "active" : ""}>
            New run
          </a>
        </nav>
        <span className="tagline muted small">Iterative reward shaping from human feedback</span>
        <button
          type="button"
          className="btn ghost small token-btn"
          title="API token (only needed when the server is not in local single-user mode)"
          onClick={() => {
            const t = window.prompt("API token (leave empty for local mode):", getToken() ?? "");
            if (t !== null) {
              setToken(t.trim() || null);
              window.location.reload();
            }
          }}
        >
          {getToken() ? "Token set" : "Token"}
        </button>
      </header>
      <main>
        {envs.error && (
          <div className="page">
            <ErrorNote error={`Could not load the environments: ${envs.error}`} />
          </div>
        )}
        {(route.page === "runs" || route.page === "new") && <RunsPage envs={list} showForm={route.page === "new"} />}
        <Suspense fallback={<div className="page muted">Loading…</div>}>
          {route.page === "run" && <RunDashboard key={route.runId} runId={route.runId} envs={list} />}
          {route.page === "review" && <ReviewPage key={`${route.runId}/${route.iteration}`} runId={route.runId} iteration={route.iteration} envs={list} />}
        </Suspense>
      </main>
    </div>
  );
}
