"""Record types the recorder itself writes into MCAP besides the bus's own messages.

* :class:`RawRecord` keeps a payload the recorder could not decode (bad frame, invalid JSON,
  unknown key): nothing on the bus is dropped, and the reason travels with it.
* :class:`LivelinessRecord` is one liveliness token appearing or disappearing (``service/**``).

:data:`RECORD_TYPES` maps every schema name the recorder can write to its pydantic model; its
JSON Schema (:func:`schema_bytes`) is what goes into the MCAP Schema record.
"""

from __future__ import annotations

import json
from functools import lru_cache

from pydantic import Field

from shared.messages import MESSAGE_TYPES, FiniteFloat, Message, json_schema


class RawRecord(Message):
    """A payload that did not decode as the type its key implies, kept verbatim (base64)."""

    key: str
    error: str = Field(description="short reason, e.g. decode, unknown_layout, nonfinite, unknown_key")
    detail: str = ""
    size: int = Field(ge=0, description="payload size in bytes")
    payload_base64: str


class LivelinessRecord(Message):
    """A liveliness token (``service/{name}/{instance}``) that appeared (alive) or went away."""

    key: str
    alive: bool
    wall_time: FiniteFloat


RECORD_TYPES: dict[str, type[Message]] = {
    **MESSAGE_TYPES,
    RawRecord.__name__: RawRecord,
    LivelinessRecord.__name__: LivelinessRecord,
}


@lru_cache(maxsize=None)
def schema_bytes(name: str) -> bytes:
    """The JSON Schema (draft 2020-12) of a record type, as bytes for an MCAP Schema record."""
    return json.dumps(json_schema(RECORD_TYPES[name]), separators=(",", ":")).encode()
