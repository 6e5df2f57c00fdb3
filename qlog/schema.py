"""Access to the machine-readable schemas in ``schemas/``."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any


@cache
def load_schema(name: str) -> dict[str, Any]:
    """Parsed JSON of ``schemas/NAME`` (shipped inside the package as qlog/schemas)."""
    text = resources.files("qlog").joinpath("schemas", name).read_text(encoding="utf-8")
    return json.loads(text)


def flight_schema() -> dict[str, Any]:
    """The normalized-flight schema (schemas/flight.schema.json)."""
    return load_schema("flight.schema.json")


def stream_fields(kind: str) -> list[dict[str, Any]]:
    """Field specs of stream ``kind`` in schema order."""
    return flight_schema()["streams"][kind]["fields"]


def field_columns(kind: str, field: str, width: int) -> list[str]:
    """On-disk column names of one field, for a field of ``width`` components."""
    for f in stream_fields(kind):
        if f["name"] == field:
            cols = f["columns"]
            if isinstance(cols, str):
                return [cols.format(i=i + 1) for i in range(width)]
            return list(cols)
    raise KeyError(f"{kind}.{field} is not in the flight schema")
