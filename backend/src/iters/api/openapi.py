"""Print the OpenAPI schema: ``python -m iters.api.openapi > frontend/openapi.json``."""
from __future__ import annotations

import json
import sys

from iters.api.app import create_app
from iters.core.envs.registry import BUILTIN_TASKS, get_task
from iters.core.spec import TaskSpec
from iters.settings import Settings


def schema() -> dict:
    """The API's OpenAPI document (built on an in-memory database; nothing is touched). Its ``env`` enums
    name the built-in environments: the committed client does not depend on the plug-ins installed here
    (a server's own /openapi.json lists its plug-ins too)."""
    app = create_app(Settings(database_url="sqlite://"), queue=_NoQueue(), catalog=_BuiltinCatalog())
    return app.openapi()


class _BuiltinCatalog:
    def list_tasks(self) -> list[TaskSpec]:
        return [get_task(name) for name in BUILTIN_TASKS]

    def get_task(self, name: str) -> TaskSpec | None:
        return get_task(name) if name in BUILTIN_TASKS else None


class _NoQueue:
    def enqueue(self, task: str, **kwargs: object) -> None:  # pragma: no cover
        raise RuntimeError("no queue in the schema dump")


if __name__ == "__main__":
    json.dump(schema(), sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write("\n")
