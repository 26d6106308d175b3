"""What each bus key carries, and turning one received payload into one MCAP record.

Keys map to types by pattern (first match wins; see shared/keys.py for the key table):
binary joint states become ROS 2 ``sensor_msgs/msg/JointState`` (CDR, :mod:`shared.ros2`), with
their mocap file and frame (when they have one) beside them as a JSON :class:`JointStateOrigin`
on ``<key>/origin``; joint commands become JSON :class:`~shared.messages.JointStateRecord`; JSON
messages are validated against their pydantic model and written as they came; anything that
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

import numpy as np
import orjson
import zenoh

from shared import keys, limits
from shared.codec import (
    FLAG_NAMES,
    HEADER,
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
    (keys.ALL_RECOGNITION_BATCHES, "RecognitionBatch"),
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
#: A run of at least this many joint frames of one key in one poll is encoded as a block.
BLOCK_MIN = 4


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
        # a key's kind is a function of the key: a plain dict, emptied when full, bounds it as well as
        # an LRU and costs a lookup (kind() runs for every sample the recorder takes)
        self._kinds: dict[str, str | None] = {}
        self._names_json: limits.BoundedDict = limits.BoundedDict(limits.MAX_LAYOUTS)
        self._names_by_id: dict[int, tuple[tuple[str, ...], orjson.Fragment]] = {}
        self._seq: limits.BoundedDict = limits.BoundedDict(limits.MAX_TRACKED_KEYS)
        self.cdr = ros2.JointStateCdr()
        self._templates: limits.BoundedDict = limits.BoundedDict(limits.MAX_TRACKED_KEYS)

    def kind(self, key: str) -> str | None:
        try:
            return self._kinds[key]
        except KeyError:
            if len(self._kinds) >= limits.MAX_TRACKED_KEYS:
                self._kinds.clear()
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
        if kind == "RecognitionBatch":  # a run of frames: timed by its last, numbered by its counter
            t, seq = msg.stamp[-1], msg.counter
        # the payload as it came: it validated against the model (the schema written beside it), so
        # re-encoding would only cost time (a third of a result's decoding here)
        return Decoded(key, kind, bytes(payload), recv_ns if t is None else seconds_to_ns(t, recv_ns),
                       self._next_seq(key) if seq is None else seq & 0xFFFFFFFF, msg)

    def liveliness(self, key: str, alive: bool, recv_ns: int) -> Decoded:
        rec = LivelinessRecord(key=key, alive=alive, wall_time=recv_ns / 1e9)
        return Decoded(key, LivelinessRecord.__name__, encode_message(rec), recv_ns, self._next_seq(key), rec)

    def block_template(self, key: str, payload: bytes, labels: bytes | None = None) -> JointState | None:
        """A frame of ``key`` the codec decoded, with these label bytes (stream and source, as in the
        payload): from the cache when one was seen, else by decoding ``payload``; None unless it is a
        valid state frame without inline names, source or source frame (those go frame by frame)."""
        head = HEADER.size
        hit = self._templates.get(key)
        if hit is not None and labels is not None and hit[0] == labels and len(payload) == hit[2]:
            return hit[1]
        try:
            state = decode_joint_state(payload)
        except CodecError:
            return None
        if payload[4] & FLAG_NAMES or state.source or state.frame != -1:
            return None
        size = len(payload)
        labels_end = size - 8 * len(state.names) * (2 if state.velocities is not None else 1)
        self._templates[key] = (payload[head:labels_end], state, size)
        return state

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
            data = self.cdr.encode(js.stamp, js.names, js.positions, js.velocities)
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


@dataclass(slots=True)
class JointBlock:
    """k joint-state frames of one size and layout (of any keys), MCAP-ready: row i of ``rows``
    (k, size) uint8 is frame i's CDR message, on topic ``keys[i]``; the frames' values beside."""

    keys: list[str]
    names: tuple[str, ...]
    streams: list[str]
    rows: np.ndarray
    publish_ns: np.ndarray
    sequences: np.ndarray  # MCAP sequence (seq mod 2^32)
    seqs: np.ndarray  # the frames' seq
    stamps: np.ndarray
    positions: np.ndarray  # (k, n) rad
    velocities: np.ndarray | None

    schema = ros2.JOINT_STATE

    def __len__(self) -> int:
        return len(self.rows)

    def state(self, i: int) -> JointState:
        """Frame i as the codec would have decoded it."""
        return JointState(self.names, self.positions[i], None if self.velocities is None else self.velocities[i],
                          float(self.stamps[i]), int(self.seqs[i]), self.streams[i])


def joint_block(decoder: Decoder, keys_: list[str], payloads: list[bytes]) -> JointBlock | None:
    """Frames of one payload size as one block when they are alike (the header and layout of a
    state frame without inline names or origin) and all valid; None otherwise, and the caller
    decodes them one by one. Both paths accept and reject the same frames: the first frame of each
    key and label goes through the codec (remembered per key), the others must equal it where
    the codec's checks look and pass the same limits on seq, stamp and values."""
    size = len(payloads[0])
    if len(payloads) < BLOCK_MIN or any(len(p) != size for p in payloads):
        return None
    arr = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), size)
    first = decoder.block_template(keys_[0], payloads[0])
    if first is None:
        return None
    n = len(first.names)
    labels_end = size - 8 * n * (2 if first.velocities is not None else 1)
    head = HEADER.size
    # magic..count (0:8), layout id and source frame (24:40) must be the first frame's
    same = np.r_[0:8, 24:head]
    if not (arr[:, same] == arr[0, same]).all():
        return None
    # the labels (stream, source) of each key's first frame must be ones the codec accepted for
    # that key, and every other frame of the key must carry the same labels
    first_of: dict[str, int] = {}
    index = [first_of.setdefault(key, i) for i, key in enumerate(keys_)]
    streams_of = {}
    for key, i in first_of.items():
        known = decoder.block_template(key, payloads[i], payloads[i][head:labels_end])
        if known is None:
            return None
        streams_of[key] = known.stream
    if not (arr[:, head:labels_end] == arr[index, head:labels_end]).all():
        return None
    streams = [streams_of[key] for key in keys_]
    seqs = arr[:, 8:16].copy().view("<i8").ravel()
    stamps = arr[:, 16:24].copy().view("<f8").ravel()
    values = arr[:, labels_end:].copy().view("<f8")
    if not (np.isfinite(stamps).all() and (stamps >= 0).all() and (stamps <= limits.MAX_TIME_S).all()
            and (seqs >= 0).all() and (seqs <= limits.MAX_SEQ).all() and np.isfinite(values).all()):
        return None
    positions, velocities = (values[:, :n], values[:, n:]) if first.velocities is not None else (values, None)
    rows = decoder.cdr.encode_rows(stamps, first.names, positions, velocities)
    publish_ns = np.round(stamps * 1e9).astype(np.int64)
    return JointBlock(list(keys_), first.names, streams, rows, publish_ns, seqs & 0xFFFFFFFF, seqs, stamps,
                      positions, velocities)


def raw(key: str, payload: bytes, recv_ns: int, error: str, detail: str) -> Decoded:
    """A payload kept verbatim on ``_raw/<key>`` with why it did not decode (its first
    limits.MAX_JSON_BYTES bytes: ``size`` says how long it was)."""
    rec = RawRecord(key=limits.clip(key, limits.MAX_KEY_CHARS), error=error, detail=limits.clip(detail, 500),
                    size=len(payload), payload_base64=base64.b64encode(payload[:limits.MAX_JSON_BYTES]).decode())
    return Decoded(RAW_PREFIX + key, RawRecord.__name__, encode_message(rec), recv_ns, 0, None, error, detail)
