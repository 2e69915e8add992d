"""A small typed client of the public REST API (``/api/v1``), with retries.

Only httpx and the standard library: this is what scripted users import. Idempotent requests
(GET, DELETE, ``submit``, ``stop``) are retried on transport errors and 502/503/504; a mark POST is
only retried when the connection could not be opened (so a mark is never posted twice).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Iterable

import httpx

API_PREFIX = "/api/v1"
RETRY_STATUS = (502, 503, 504)
TERMINAL_RUN_STATUSES = ("stopped", "done", "failed")


class ApiError(RuntimeError):
    """A 4xx/5xx answer of the API, with its status code and message."""

    def __init__(self, status_code: int, message: str, body: Any = None) -> None:
        super().__init__(f"HTTP {status_code}: {message}")
        self.status_code = status_code
        self.message = message
        self.body = body


@dataclass(frozen=True)
class Feature:
    name: str
    low: float
    high: float
    kind: str


class ItersClient:
    """Typed access to runs, iterations, trajectories and marks of an ITERS Studio server."""

    def __init__(
        self,
        base_url: str,
        token: str | None = None,
        *,
        timeout: float = 30.0,
        retries: int = 5,
        backoff_s: float = 0.5,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        base = base_url.rstrip("/")
        if not base.endswith(API_PREFIX):
            base += API_PREFIX
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=base, headers=headers, timeout=timeout, transport=transport)
        self.retries = retries
        self.backoff_s = backoff_s

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "ItersClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- transport -------------------------------------------------------------------------
    def request(self, method: str, path: str, *, idempotent: bool | None = None, **kw: Any) -> Any:
        """Send one request, retrying where it is safe; returns the decoded JSON (or None)."""
        if idempotent is None:
            idempotent = method.upper() in ("GET", "HEAD", "PUT", "DELETE")
        attempt = 0
        while True:
            attempt += 1
            try:
                resp = self._http.request(method, path, **kw)
            except (httpx.ConnectError, httpx.ConnectTimeout, httpx.PoolTimeout):
                if attempt > self.retries:
                    raise
            except httpx.TransportError:
                if not idempotent or attempt > self.retries:
                    raise
            else:
                if resp.status_code in RETRY_STATUS and idempotent and attempt <= self.retries:
                    pass
                elif resp.status_code >= 400:
                    try:
                        body = resp.json()
                    except ValueError:
                        body = resp.text
                    msg = body.get("detail", body) if isinstance(body, dict) else body
                    raise ApiError(resp.status_code, str(msg), body)
                else:
                    return resp.json() if resp.content else None
            time.sleep(self.backoff_s * 2 ** (attempt - 1))

    # ---- environments and runs -------------------------------------------------------------
    def envs(self) -> list[dict[str, Any]]:
        return self.request("GET", "/envs")

    def env(self, name: str) -> dict[str, Any]:
        for e in self.envs():
            if e.get("name") == name:
                return e
        raise ApiError(404, f"environment {name!r} not offered by the server")

    def create_run(self, env: str, **params: Any) -> dict[str, Any]:
        """``POST /runs`` with the environment name and ITERS parameters (k, n, m, l, p, lmbda, seed...)."""
        return self.request("POST", "/runs", json={"env": env, **params}, idempotent=False)

    def runs(self) -> list[dict[str, Any]]:
        return self.request("GET", "/runs")["items"]

    def run(self, run_id: int) -> dict[str, Any]:
        return self.request("GET", f"/runs/{run_id}")

    def stop(self, run_id: int) -> dict[str, Any]:
        return self.request("POST", f"/runs/{run_id}/stop", idempotent=True)

    def resume(self, run_id: int) -> dict[str, Any]:
        """Resume a stopped or failed run where it stood (409 for a done run)."""
        return self.request("POST", f"/runs/{run_id}/resume", idempotent=True)

    def delete_run(self, run_id: int) -> None:
        """Delete a stopped/done/failed run (409 while it is active: ``stop`` it first)."""
        self.request("DELETE", f"/runs/{run_id}")

    # ---- iterations ------------------------------------------------------------------------
    def iterations(self, run_id: int) -> list[dict[str, Any]]:
        return self.request("GET", f"/runs/{run_id}/iterations")["items"]

    def iteration(self, run_id: int, i: int) -> dict[str, Any]:
        return self.request("GET", f"/runs/{run_id}/iterations/{i}")

    def trajectories(self, run_id: int, i: int) -> list[dict[str, Any]]:
        return self.request("GET", f"/runs/{run_id}/iterations/{i}/trajectories")["items"]

    def marks(self, run_id: int, i: int) -> list[dict[str, Any]]:
        return self.request("GET", f"/runs/{run_id}/iterations/{i}/marks")["items"]

    def add_mark(
        self, run_id: int, i: int, trajectory: int, start_step: int, end_step: int,
        explanation: dict[str, Any],
    ) -> dict[str, Any]:
        """Post one mark: ``trajectory`` is the trajectory id the API gave, steps inclusive."""
        body = {"trajectory_id": trajectory, "start_step": start_step, "end_step": end_step,
                "explanation": explanation}
        return self.request("POST", f"/runs/{run_id}/iterations/{i}/marks", json=body, idempotent=False)

    def delete_mark(self, run_id: int, i: int, mark_id: int) -> None:
        self.request("DELETE", f"/runs/{run_id}/iterations/{i}/marks/{mark_id}")

    def submit(self, run_id: int, i: int) -> dict[str, Any]:
        return self.request("POST", f"/runs/{run_id}/iterations/{i}/submit", idempotent=True)

    # ---- waiting ---------------------------------------------------------------------------
    def wait_for(
        self, run_id: int, statuses: Iterable[str], *, after: int = 0,
        timeout_s: float = 3600.0, poll_s: float = 0.5,
    ) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """Poll until an iteration with index > ``after`` reaches one of ``statuses``, or the run ends.

        Returns (run, iteration); iteration is None when the run reached a terminal status first.
        """
        wanted = set(statuses)
        deadline = time.monotonic() + timeout_s
        while True:
            run = self.run(run_id)
            its = [it for it in self.iterations(run_id) if int(it.get("index", 0)) > after]
            for it in sorted(its, key=lambda it: int(it["index"])):
                if it.get("status") in wanted:
                    return run, it
            if run.get("status") in TERMINAL_RUN_STATUSES:
                return run, None
            if time.monotonic() > deadline:
                raise TimeoutError(f"run {run_id}: no iteration > {after} in {sorted(wanted)} "
                                   f"after {timeout_s:.0f}s (run status {run.get('status')})")
            time.sleep(poll_s)
