"""Pages of the documentation site generated from the code, and the MkDocs hook that adds them.

mkdocs.yml names this file under ``hooks``; at build time it adds:

- ``reference/rest-api.md``: every route of the REST API from the app's OpenAPI schema
  (``iters.api.openapi.schema``, built on an in-memory database; no torch is imported);
- ``concepts/run-parameters-table.md`` is not a file: the run-parameter tables are put into
  ``concepts/run-parameters.md`` where it says ``<!-- run-params -->``, from ``RunParams`` and each
  environment's defaults (``iters.core.params.describe_params``);
- ``results/...``: the committed results files (``bench/results``), so that a figure in the docs links to
  the file it comes from and ``mkdocs build --strict`` fails when that file is missing;
- ``screenshots/...``: the browser end-to-end test's screenshots (``frontend/e2e/screenshots``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
SCREENSHOTS = ROOT / "frontend" / "e2e" / "screenshots"  # taken by the browser end-to-end test
PARAMS_MARKER = "<!-- run-params -->"
METHODS = ("get", "post", "put", "patch", "delete")


# ----------------------------------------------------------------------------- REST API
def _type(schema: dict[str, Any]) -> str:
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        return f"[`{name}`](#{name.lower()})"
    if "anyOf" in schema:
        return " or ".join(_type(s) for s in schema["anyOf"])
    if schema.get("type") == "array":
        return f"list of {_type(schema.get('items', {}))}"
    if "enum" in schema:
        return " \\| ".join(f"`{v}`" for v in schema["enum"])
    if "const" in schema:
        return f"`{schema['const']}`"
    return f"`{schema.get('type', 'any')}`"


def _cell(text: Any) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _bounds(schema: dict[str, Any]) -> str:
    parts = []
    for key, sign in (("minimum", "≥"), ("maximum", "≤"), ("minLength", "length ≥"), ("maxLength", "length ≤")):
        if key in schema:
            parts.append(f"{sign} {schema[key]}")
    return ", ".join(parts)


def rest_api_page(schema: dict[str, Any]) -> str:
    """Markdown for every route (method, path, what it does, parameters, body, answers) and every schema."""
    out = ["# REST API reference", "",
           "<!-- generated from the OpenAPI schema by scripts/docs_pages.py at build time -->", "",
           f"{schema['info'].get('title', '')} {schema['info'].get('version', '')}: every route under `/api/v1`, "
           "generated from the app's OpenAPI schema. A running server serves the same schema at "
           "`/api/v1/openapi.json` and an interactive page at `/api/v1/docs`. Errors answer with an "
           "[`ErrorOut`](#errorout) body whose `detail` says what to fix.", ""]
    out += ["| method | path | summary |", "|---|---|---|"]
    for path, ops in schema["paths"].items():
        for method in METHODS:
            if method in ops:
                op = ops[method]
                out.append(f"| `{method.upper()}` | [`{path}`](#{op['operationId'].lower()}) | {_cell(op.get('summary', ''))} |")
    out.append("")
    for path, ops in schema["paths"].items():
        for method in METHODS:
            if method not in ops:
                continue
            op = ops[method]
            out += [f"## `{method.upper()} {path}` {{ #{op['operationId'].lower()} }}", ""]
            if op.get("description"):
                out += [op["description"].replace("``", "`"), ""]
            params = op.get("parameters") or []
            if params:
                out += ["| parameter | in | type | required | bounds | description |", "|---|---|---|---|---|---|"]
                for p in params:
                    s = p.get("schema", {})
                    out.append(f"| `{p['name']}` | {p['in']} | {_type(s)} | {'yes' if p.get('required') else 'no'} | "
                               f"{_bounds(s)} | {_cell(p.get('description') or s.get('description', ''))} |")
                out.append("")
            body = (op.get("requestBody") or {}).get("content", {})
            for ctype, c in body.items():
                out += [f"Body ({ctype}): {_type(c.get('schema', {}))}", ""]
            out += ["| status | answer | body |", "|---|---|---|"]
            for code, r in op.get("responses", {}).items():
                kinds = [f"{_type(c['schema'])} ({ct})" if "schema" in c else ct for ct, c in (r.get("content") or {}).items()]
                out.append(f"| {code} | {_cell(r.get('description', ''))} | {', '.join(kinds)} |")
            out.append("")
    out += ["## Schemas", ""]
    for name, s in schema["components"]["schemas"].items():
        out += [f"### {name} {{ #{name.lower()} }}", ""]
        if s.get("description"):
            out += [_cell(s["description"]), ""]
        props = s.get("properties") or {}
        required = set(s.get("required") or [])
        if props:
            out += ["| field | type | required | bounds | description |", "|---|---|---|---|---|"]
            for f, fs in props.items():
                out.append(f"| `{f}` | {_type(fs)} | {'yes' if f in required else 'no'} | {_bounds(fs)} | "
                           f"{_cell(fs.get('description', ''))} |")
            out.append("")
        elif "enum" in s:
            out += [f"One of {_type(s)}.", ""]
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------- run parameters
def _value(v: Any) -> str:
    if v is None:
        return "–"
    return f"`{json.dumps(v, ensure_ascii=False)}`" if not isinstance(v, str) else f"`{v}`"


def run_params_tables() -> str:
    """One table of every run parameter (type, bounds, what it does) and one of each environment's defaults."""
    from iters.core.envs.registry import list_tasks
    from iters.core.params import describe_params, param_fields

    fields = param_fields()
    out = ["| parameter | type | bounds | what it does |", "|---|---|---|---|"]
    for f in fields:
        kind = " \\| ".join(f"`{c}`" for c in f["choices"]) if f["choices"] else f["kind"]
        bounds = ", ".join(x for x in (f"≥ {f['minimum']}" if f["minimum"] is not None else "",
                                        f"≤ {f['maximum']}" if f["maximum"] is not None else "") if x)
        out.append(f"| `{f['name']}` | {kind} | {bounds} | {_cell(f['description'])} |")
    tasks = list_tasks()
    defaults = {t.name: {d["name"]: d["default"] for d in describe_params(t)} for t in tasks}
    out += ["", "Defaults per environment (what a parameter left out of `POST /runs` resolves to):", "",
            "| parameter | " + " | ".join(t.name for t in tasks) + " |", "|---|" + "---|" * len(tasks)]
    for f in fields:
        if f["name"] in ("dqn", "env_kwargs"):
            continue
        out.append(f"| `{f['name']}` | " + " | ".join(_value(defaults[t.name][f["name"]]) for t in tasks) + " |")
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------- MkDocs hooks
def on_files(files: Any, config: Any) -> Any:
    """Add the generated REST page and the committed results files to the site."""
    from mkdocs.structure.files import File

    from iters.api.openapi import schema

    files.append(File.generated(config, "reference/rest-api.md", content=rest_api_page(schema())))
    for root, prefix, suffixes in ((RESULTS, "results/", (".json", ".csv", ".png")), (SCREENSHOTS, "screenshots/", (".png",))):
        for path in sorted(root.rglob("*")):
            if path.is_file() and path.suffix in suffixes and "logs" not in path.parts:
                uri = prefix + path.relative_to(root).as_posix()
                if files.get_file_from_path(uri) is None:
                    files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if PARAMS_MARKER in markdown:
        markdown = markdown.replace(PARAMS_MARKER, run_params_tables())
    return markdown
