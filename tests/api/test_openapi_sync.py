"""The committed frontend client must match the API: ``frontend/openapi.json`` is the schema the
backend serves (``iters.api.openapi``), so a stale client fails here rather than at run time."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from iters.api.openapi import schema

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "frontend" / "openapi.json"
REGENERATE = (
    "frontend/openapi.json is stale; regenerate it and the typed client with:\n"
    "  .venv/bin/python -m iters.api.openapi > frontend/openapi.json\n"
    "  cd frontend && npm run gen:api   # rewrites src/api/schema.d.ts\n"
    "then fix any TypeScript errors (npm run typecheck) and commit both files."
)


def _differences(a: Any, b: Any, where: str = "") -> list[str]:
    """Key paths (joined with " > ") where the committed and live schemas differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for key in sorted(set(a) | set(b)):
            here = f"{where} > {key}" if where else key
            if key not in a:
                out.append(f"{here}: missing from frontend/openapi.json")
            elif key not in b:
                out.append(f"{here}: no longer in the API")
            else:
                out += _differences(a[key], b[key], here)
        return out
    return [] if a == b else [f"{where or '(root)'}: differs"]


def test_committed_openapi_matches_the_api() -> None:
    committed = json.loads(COMMITTED.read_text(encoding="utf-8"))
    live = json.loads(json.dumps(schema()))  # normalise tuples etc. as the dump does
    diffs = _differences(committed, live)
    shown = "\n".join(f"  {d}" for d in diffs[:20]) + (f"\n  ... {len(diffs) - 20} more" if len(diffs) > 20 else "")
    assert not diffs, f"{REGENERATE}\n\nDifferences:\n{shown}"
