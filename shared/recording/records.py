"""Record types the recorder itself writes into MCAP besides the bus's own messages.

* :class:`RawRecord` keeps a payload the recorder could not decode (bad frame, invalid JSON,
  unknown key): nothing on the bus is dropped, and the reason travels with it.
* :class:`LivelinessRecord` is one liveliness token appearing or disappearing (``service/**``).
* :class:`JointStateOrigin` is where a replayed joint-state frame came from (mocap file, frame).

:data:`RECORD_TYPES` maps every JSON schema name the recorder can write to its pydantic model; its
JSON Schema (:func:`schema_bytes`) is what goes into the MCAP Schema record. :func:`mcap_schema`
gives every schema the recorder writes, JSON or not (ROS 2 joint states, Foxglove's protobuf).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache

from pydantic import Field

from shared.messages import MESSAGE_TYPES, FiniteFloat, Message, json_schema


class RawRecord(Message):
    """A payload that did not decode as the type its key implies, kept verbatim (base64)."""

    key: str
    error: str = Field(description="short reason, e.g. decode, unknown_layout, nonfinite, unknown_key")
    detail: str = ""
    size: int = Field(ge=0, description="payload size in bytes")
    payload_base64: str = Field(description="the payload, base64; its first shared.limits.MAX_JSON_BYTES bytes when longer")


class LivelinessRecord(Message):
    """A liveliness token (``service/{name}/{instance}``) that appeared (alive) or went away."""

    key: str
    alive: bool
    wall_time: FiniteFloat


class JointStateOrigin(Message):
    """Where a joint-state frame came from, recorded beside its sensor_msgs/msg/JointState."""

    seq: int
    stamp: FiniteFloat = Field(description="the frame's time (its header.stamp), s")
    source: str = Field(default="", description="e.g. the mocap file a replayed frame came from")
    frame: int = Field(default=-1, description="frame number in the source, -1 if none")


RECORD_TYPES: dict[str, type[Message]] = {
    **MESSAGE_TYPES,
    RawRecord.__name__: RawRecord,
    LivelinessRecord.__name__: LivelinessRecord,
    JointStateOrigin.__name__: JointStateOrigin,
}


@dataclass(frozen=True)
class McapSchema:
    """How a record type is written into MCAP: its schema record and its channels' message encoding."""

    encoding: str  # MCAP schema encoding: jsonschema, ros2msg, protobuf
    data: bytes
    message_encoding: str  # json, cdr, protobuf


@lru_cache(maxsize=None)
def mcap_schema(name: str) -> McapSchema:
    """The MCAP schema of any record type the recorder writes, by schema name."""
    from shared import ros2

    if name in RECORD_TYPES:
        return McapSchema("jsonschema", schema_bytes(name), "json")
    if name == ros2.JOINT_STATE:
        return McapSchema(ros2.SCHEMA_ENCODING, ros2.definition(name), ros2.MESSAGE_ENCODING)
    from shared.recording import foxglove

    if foxglove.is_foxglove(name):
        return McapSchema("protobuf", foxglove.schema_data(name), "protobuf")
    raise KeyError(f"no MCAP schema for record type {name!r}")


@lru_cache(maxsize=None)
def schema_bytes(name: str) -> bytes:
    """The JSON Schema (draft 2020-12) of a record type, as bytes for an MCAP Schema record."""
    return json.dumps(json_schema(RECORD_TYPES[name]), separators=(",", ":")).encode()
