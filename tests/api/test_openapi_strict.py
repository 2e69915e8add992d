"""The OpenAPI schema is as strict as the server: what it allows, the server takes (no NUL in text,
registered env names only (the committed schema names the built-in ones), a validate body with its context), and the Idempotency-Key header is in it."""
from __future__ import annotations

import re

from api_support import RecordingQueue

from iters.api.app import create_app
from iters.api.openapi import schema
from iters.core.envs.registry import BUILTIN_TASKS, task_names
from iters.settings import Settings

DOC = schema()
SCHEMAS = DOC["components"]["schemas"]


def _strings(node: object, where: str = ""):
    """(path, schema) of every string schema below ``node``."""
    if isinstance(node, dict):
        if node.get("type") == "string":
            yield where, node
        for k, v in node.items():
            yield from _strings(v, f"{where}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _strings(v, f"{where}[{i}]")


def test_request_strings_the_server_rejects_nul_in_say_so() -> None:
    for model in ("RunCreate", "FeatureExplanation", "RuleExplanation"):
        for where, s in _strings(SCHEMAS[model], model):
            if "enum" in s or "const" in s:
                continue
            sample = "agent_x" if where.endswith("features.items") else "abc"  # feature names: the envs' own
            assert "pattern" in s and re.fullmatch(s["pattern"], sample) and not re.search(s["pattern"], "a\x00b"), where


def _env_enums(schemas: dict) -> list[set[str]]:
    env = schemas["RuleValidateIn"]["properties"]["env"]
    return [set(schemas["RunCreate"]["properties"]["env"]["enum"])] + \
        [set(s["enum"]) for s in env.get("anyOf", [env]) if s.get("type") == "string"]


def test_env_names_are_an_enum_of_the_built_in_envs() -> None:
    """The committed schema (the client's) names the package's own environments, whatever is installed."""
    assert _env_enums(SCHEMAS) == [set(BUILTIN_TASKS)] * 2


def test_a_servers_own_schema_names_its_plug_ins_too() -> None:
    app = create_app(Settings(database_url="sqlite://"), queue=RecordingQueue())
    names = set(task_names())
    assert "mountaincar" in names and _env_enums(app.openapi()["components"]["schemas"]) == [names] * 2


def test_a_validate_body_needs_env_run_or_trajectory() -> None:
    model = SCHEMAS["RuleValidateIn"]
    alternatives = [alt for part in model.get("allOf", []) for alt in part.get("anyOf", [])]
    required = sorted(tuple(a.get("required", [])) for a in alternatives)
    assert required == [("env",), ("run_id",), ("trajectory_id",)], model


def test_integers_in_request_bodies_are_integers() -> None:
    for model in ("RunCreate", "MarkIn", "MarkPatch", "RuleValidateIn"):
        for name, prop in SCHEMAS[model]["properties"].items():
            kinds = {s.get("type") for s in prop.get("anyOf", [prop])}
            if "integer" in kinds:
                assert kinds <= {"integer", "null"}, (model, name, prop)


def test_mark_post_documents_the_idempotency_key() -> None:
    op = DOC["paths"]["/api/v1/runs/{run_id}/iterations/{index}/marks"]["post"]
    params = {p["name"]: p for p in op["parameters"]}
    assert params["Idempotency-Key"]["in"] == "header"
    assert params["Idempotency-Key"]["schema"].get("maxLength")


def test_429_and_409_are_documented_where_they_happen() -> None:
    assert "429" in DOC["paths"]["/api/v1/runs/{run_id}/events"]["get"]["responses"]
    assert "409" in DOC["paths"]["/api/v1/runs/{run_id}/iterations/{index}/marks"]["post"]["responses"]


def test_the_bearer_token_is_optional_in_the_schema_exactly_when_the_server_takes_requests_without_one(
        tmp_path) -> None:
    from fastapi.testclient import TestClient

    from iters.api.app import create_app
    from iters.settings import Settings
    from iters.store.migrate import upgrade_db

    url = f"sqlite:///{tmp_path / 'sec.db'}"
    upgrade_db(url)
    for auth in (False, True):
        client = TestClient(create_app(Settings(database_url=url, auth_required=auth, secret_key="s" * 20)))
        doc = client.get("/api/v1/openapi.json").json()
        ops = [op for path in doc["paths"].values() for op in path.values() if isinstance(op, dict) and "security" in op]
        assert ops and all(({} in op["security"]) is (not auth) for op in ops)
        assert client.get("/api/v1/runs").status_code == (401 if auth else 200)


def test_simulated_users_are_an_enum_narrowed_per_environment() -> None:
    from iters.api.openapi import schema
    from iters.core.envs.registry import BUILTIN_TASKS, get_task

    run_create = schema()["components"]["schemas"]["RunCreate"]
    every = set(run_create["properties"]["simulated_user"]["enum"])
    narrowed = {rule["if"]["properties"]["env"]["const"]: set(rule["then"]["properties"]["simulated_user"]["enum"])
                for rule in run_create.get("allOf", []) if "simulated_user" in rule.get("then", {}).get("properties", {})}
    for name in BUILTIN_TASKS:
        users = {"default", *get_task(name).user_variants}
        assert users <= every and narrowed.get(name, every) == users, name
