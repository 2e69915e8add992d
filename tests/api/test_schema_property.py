"""Property-based test of the OpenAPI schema (schemathesis): no 5xx, no response that breaks its schema, no
schema-violating request accepted, no schema-valid request refused (a 4xx other than 401, 403, 404, 409 or 429),
a 405 for a method the schema does not list, a missing required header refused.

Runs against the real app on a seeded SQLite database (a run awaiting feedback with trajectories and
a mark, so that generated ids hit real rows), with a bounded number of examples per operation.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import schemathesis
from api_support import World
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    ignored_auth,
    missing_required_header,
    negative_data_rejection,
    positive_data_acceptance,
    response_schema_conformance,
    status_code_conformance,
    unsupported_method,
)

from iters.store.migrate import upgrade_db

_tmp = Path(tempfile.mkdtemp(prefix="iters-schemathesis-"))
_url = f"sqlite:///{_tmp / 'st.db'}"
upgrade_db(_url)
WORLD = World(_url)
_run = WORLD.create_run(l=4)
WORLD.worker_summary(_run["id"], 1, m=2, T=8)
_traj = WORLD.trajectories(_run["id"])[0]["id"]
WORLD.client.post(f"/api/v1/runs/{_run['id']}/iterations/1/marks", json={
    "trajectory_id": _traj, "start_step": 0, "end_step": 1, "explanation": {"kind": "action"}})

schema = schemathesis.openapi.from_asgi("/api/v1/openapi.json", WORLD.app).exclude(path_regex=r"/events$")
# Every check of `schemathesis run --checks all`.
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance,
          negative_data_rejection, positive_data_acceptance, missing_required_header, unsupported_method,
          ignored_auth]


@schema.parametrize()
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_schema(case: schemathesis.Case) -> None:
    case.call_and_validate(checks=CHECKS)
