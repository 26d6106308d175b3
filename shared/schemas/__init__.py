"""Committed JSON Schemas of the primitive file and of every bus message.

Regenerate after changing a model: ``python -m shared.schemas`` (a test checks they agree).
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel

SCHEMA_DIR = Path(__file__).parent


def all_models() -> dict[str, type[BaseModel]]:
    from shared.messages import MESSAGE_TYPES
    from shared.primitive import Primitive

    return {"primitive": Primitive, **MESSAGE_TYPES}


def schema_text(model: type[BaseModel]) -> str:
    from shared.messages import json_schema

    return json.dumps(json_schema(model), indent=2, sort_keys=True) + "\n"


def schema_path(name: str) -> Path:
    return SCHEMA_DIR / f"{name}.schema.json"


def write_all() -> list[Path]:
    written = []
    for name, model in all_models().items():
        path = schema_path(name)
        path.write_text(schema_text(model), encoding="utf-8")
        written.append(path)
    return written
