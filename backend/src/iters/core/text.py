"""Text a person typed: no NUL characters (PostgreSQL cannot store them), said in the JSON schema too."""
from __future__ import annotations

from typing import Annotated, Any

from pydantic import AfterValidator, GetJsonSchemaHandler
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema

# Text without NUL, as a JSON-schema pattern.
NO_NUL_PATTERN = "^[^\\u0000]*$"


def no_nul(value: str) -> str:
    """``value``, or ValueError when it holds a NUL character."""
    if "\x00" in value:
        raise ValueError("text must not contain NUL (\\u0000) characters")
    return value


class NoNulInSchema:
    """Adds :data:`NO_NUL_PATTERN` to a string's JSON schema (``propertyNames`` for a dict's keys)."""

    def __get_pydantic_json_schema__(self, core_schema: CoreSchema, handler: GetJsonSchemaHandler) -> JsonSchemaValue:
        schema = handler(core_schema)
        if schema.get("type") == "string":
            schema.setdefault("pattern", NO_NUL_PATTERN)
        elif schema.get("type") == "object":
            schema.setdefault("propertyNames", {"pattern": NO_NUL_PATTERN})
        return schema


SafeStr = Annotated[str, AfterValidator(no_nul), NoNulInSchema()]


def json_no_nul(value: Any) -> Any:
    """Reject NUL characters anywhere in a JSON value."""
    if isinstance(value, str):
        no_nul(value)
    elif isinstance(value, dict):
        for k, v in value.items():
            no_nul(str(k))
            json_no_nul(v)
    elif isinstance(value, list):
        for v in value:
            json_no_nul(v)
    return value
