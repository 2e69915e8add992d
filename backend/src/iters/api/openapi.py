"""Print the OpenAPI schema: ``python -m iters.api.openapi > frontend/openapi.json``."""
from __future__ import annotations

import json
import sys

from iters.api.app import create_app
from iters.settings import Settings


def schema() -> dict:
    """The API's OpenAPI document (built on an in-memory database; nothing is touched)."""
    app = create_app(Settings(database_url="sqlite://"), queue=_NoQueue())
    return app.openapi()


class _NoQueue:
    def enqueue(self, task: str, **kwargs: object) -> None:  # pragma: no cover
        raise RuntimeError("no queue in the schema dump")


if __name__ == "__main__":
    json.dump(schema(), sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write("\n")
