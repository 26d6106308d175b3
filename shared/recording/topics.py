"""What each bus key carries, and turning one received payload into one MCAP record.

Keys map to types by pattern (first match wins; see shared/keys.py for the key table):
binary joint states become ROS 2 ``sensor_msgs/msg/JointState`` (CDR, :mod:`shared.ros2`), with
their mocap file and frame (when they have one) beside them as a JSON :class:`JointStateOrigin`
on ``<key>/origin``; joint commands become JSON :class:`~shared.messages.JointStateRecord`; JSON
messages are validated against their pydantic model and re-encoded canonically; anything that
does not decode (or arrives on a key no pattern claims) is kept as a
:class:`~shared.recording.records.RawRecord` on the topic ``_raw/<key>`` with the reason, so the
recorder never drops or crashes on input.

Usage::

    decoder = Decoder()
    rec = decoder.decode("robot/ares/joint_states", payload, recv_ns=time.time_ns())
    rec.topic, rec.schema, rec.data, rec.publish_ns, rec.error
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass

import orjson
import zenoh

from shared import keys, limits
from shared.codec import (
    CodecError,
    JointCommand,
    JointState,
    NonFiniteError,
    decode_joint_command,
    decode_joint_state,
    decode_message,
    encode_message,
)
from shared import ros2
from shared.messages import MESSAGE_TYPES, Message
from shared.recording.records import JointStateOrigin, LivelinessRecord, RawRecord

JOINT_STATE = "joint_state"
JOINT_COMMAND = "joint_command"
RAW_PREFIX = "_raw/"
JOINT_SCHEMA = "JointStateRecord"  # joint commands (JSON); joint states are ros2.JOINT_STATE (CDR)
ORIGIN_SUFFIX = "/origin"

#: (key pattern, kind) in match order; kind is JOINT_STATE, JOINT_COMMAND or a MESSAGE_TYPES name.
PATTERNS: tuple[tuple[str, str], ...] = (
    (keys.ALL_ERRORS, "ErrorReport"),
    ("service/*/*/stats", "ServiceStats"),
    (keys.ALL_JOINT_STATES, JOINT_STATE),
    ("robot/*/joint_commands", JOINT_COMMAND),
    ("robot/*/events", "ControllerEvent"),
    ("recognition/*/*/*/events", "DecisionEvent"),
    (keys.ALL_RECOGNITION.replace("**", "*/*/*"), "RecognitionResult"),
    ("prediction/*/*/*", "Prediction"),
)
#: The field holding each JSON message's own time (seconds), used as the MCAP publish time.
TIME_FIELD: dict[str, str] = {
    "ControllerEvent": "sim_time", "RecognitionResult": "stamp", "DecisionEvent": "stamp",
    "Prediction": "stamp", "ErrorReport": "wall_time", "ServiceStats": "wall_time", "PerformReply": "sim_time",
}
_COMPILED = tuple((zenoh.KeyExpr(p), kind) for p, kind in PATTERNS)
#: Kinds whose ``seq`` goes up by one a message, so that a gap means lost messages (joint frames).
#: Recognition results and events carry the seq of the frame they are about: sparse by design.
CONTIGUOUS_SEQ = frozenset({JOINT_STATE, JOINT_COMMAND})


def kind_of(key: str) -> str | None:
    """The kind a key carries (JOINT_STATE, JOINT_COMMAND or a message type name), None if unknown."""
    ke = zenoh.KeyExpr(key)
    for pattern, kind in _COMPILED:
        if pattern.includes(ke):
            return kind
    return None


def seconds_to_ns(seconds: float, fallback: int) -> int:
    """Seconds as integer ns for MCAP (uint64); ``fallback`` unless a valid time (shared.limits:
    finite, in [0, MAX_TIME_S], so the product never overflows)."""
    if not limits.time_ok(seconds):
        return fallback
    return int(round(seconds * 1e9))


@dataclass(slots=True)
class Decoded:
    """One MCAP-ready record. ``value`` is the decoded object (for Rerun), None for raw and derived
    records; ``extra`` are records derived from it that go into MCAP right after it (a frame's
    origin, the Foxglove pose); ``latched`` records are repeated at the start of every MCAP file."""

    topic: str
    schema: str
    data: bytes
    publish_ns: int
    sequence: int
    value: JointState | JointCommand | Message | None = None
    error: str | None = None
    detail: str = ""
    extra: tuple[Decoded, ...] = ()
    latched: bool = False


class Decoder:
    """Turns (key, payload) into :class:`Decoded`; caches each key's kind and each layout's names JSON."""

    def __init__(self) -> None:
        # Bounded (shared.limits): keys and layouts come from the bus, so their number is untrusted.
        self._kinds: limits.BoundedDict = limits.BoundedDict(limits.MAX_TRACKED_KEYS)
        self._names_json: limits.BoundedDict = limits.BoundedDict(limits.MAX_LAYOUTS)
        self._names_by_id: dict[int, tuple[tuple[str, ...], orjson.Fragment]] = {}
        self._seq: limits.BoundedDict = limits.BoundedDict(limits.MAX_TRACKED_KEYS)
        self._cdr = ros2.JointStateCdr()

    def kind(self, key: str) -> str | None:
        try:
            return self._kinds[key]
        except KeyError:
            kind = self._kinds[key] = kind_of(key)
            return kind

    def decode(self, key: str, payload: bytes, recv_ns: int) -> Decoded:
        kind = self.kind(key)
        if kind is None:
            return raw(key, payload, recv_ns, "unknown_key", "no message type is known for this key")
        try:
            if kind == JOINT_STATE:
                return self._joint(key, decode_joint_state(payload), "state", recv_ns)
            if kind == JOINT_COMMAND:
                return self._joint(key, decode_joint_command(payload), "command", recv_ns)
            msg = decode_message(MESSAGE_TYPES[kind], payload)
        except NonFiniteError as exc:
            return raw(key, payload, recv_ns, "nonfinite", str(exc))
        except CodecError as exc:  # unknown_layout, bad_time, bad_seq, too_large, too_deep, decode
            return raw(key, payload, recv_ns, exc.code, str(exc))
        except Exception as exc:  # a decoder bug must cost one message, never the recording
            return raw(key, payload, recv_ns, "internal", f"{type(exc).__name__}: {exc}")
        field = TIME_FIELD.get(kind)
        t = getattr(msg, field, None) if field else None
        seq = getattr(msg, "seq", None)
        return Decoded(key, kind, encode_message(msg), recv_ns if t is None else seconds_to_ns(t, recv_ns),
                       self._next_seq(key) if seq is None else seq & 0xFFFFFFFF, msg)

    def liveliness(self, key: str, alive: bool, recv_ns: int) -> Decoded:
        rec = LivelinessRecord(key=key, alive=alive, wall_time=recv_ns / 1e9)
        return Decoded(key, LivelinessRecord.__name__, encode_message(rec), recv_ns, self._next_seq(key), rec)

    def _next_seq(self, key: str) -> int:
        n = self._seq.get(key, 0)
        self._seq[key] = n + 1
        return n & 0xFFFFFFFF

    def _names(self, names: tuple[str, ...]) -> orjson.Fragment:
        """The names list as pre-serialized JSON, once per layout (looked up by identity: the codec
        hands out the registry's tuple, and hashing 132 strings per frame is measurable)."""
        hit = self._names_by_id.get(id(names))
        if hit is not None and hit[0] is names:
            return hit[1]
        fragment = self._names_json.get(names)
        if fragment is None:
            fragment = self._names_json[names] = orjson.Fragment(orjson.dumps(list(names)))
        if len(self._names_by_id) > limits.MAX_LAYOUTS:
            self._names_by_id.clear()
        self._names_by_id[id(names)] = (names, fragment)
        return fragment

    def _joint(self, key: str, js: JointState | JointCommand, kind: str, recv_ns: int) -> Decoded:
        if not math.isfinite(js.stamp):
            return raw(key, b"", recv_ns, "nonfinite", f"joint frame stamp is {js.stamp}")
        publish_ns, sequence = seconds_to_ns(js.stamp, recv_ns), js.seq & 0xFFFFFFFF
        if kind == "state":
            data = self._cdr.encode(js.stamp, js.names, js.positions, js.velocities)
            origin = ()
            if js.source or js.frame >= 0:
                rec = JointStateOrigin(seq=int(js.seq), stamp=float(js.stamp), source=js.source, frame=int(js.frame))
                origin = (Decoded(key + ORIGIN_SUFFIX, JointStateOrigin.__name__, encode_message(rec), publish_ns,
                                  sequence),)
            return Decoded(key, ros2.JOINT_STATE, data, publish_ns, sequence, js, extra=origin)
        # JointStateRecord's fields in the model's order, serialized by orjson straight from the
        # numpy arrays (shortest round-trip floats, ~4x faster than building the model); tests
        # check the bytes equal JointStateRecord(...).model_dump_json().
        record = {
            "kind": kind, "stream": js.stream, "seq": int(js.seq), "stamp": float(js.stamp),
            "names": self._names(js.names), "positions": js.positions, "velocities": None, "kp": js.kp,
            "source": js.source, "frame": int(js.frame),
        }
        data = orjson.dumps(record, option=orjson.OPT_SERIALIZE_NUMPY)
        return Decoded(key, JOINT_SCHEMA, data, publish_ns, sequence, js)


def raw(key: str, payload: bytes, recv_ns: int, error: str, detail: str) -> Decoded:
    """A payload kept verbatim on ``_raw/<key>`` with why it did not decode (its first
    limits.MAX_JSON_BYTES bytes: ``size`` says how long it was)."""
    rec = RawRecord(key=limits.clip(key, limits.MAX_KEY_CHARS), error=error, detail=limits.clip(detail, 500),
                    size=len(payload), payload_base64=base64.b64encode(payload[:limits.MAX_JSON_BYTES]).decode())
    return Decoded(RAW_PREFIX + key, RawRecord.__name__, encode_message(rec), recv_ns, 0, None, error, detail)
