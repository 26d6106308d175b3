"""The one message codec: compact binary joint frames and JSON for everything else.

Joint streams are the hot path (100 Hz per robot, up to tens of kHz into a classifier), so a
:class:`JointState` or :class:`JointCommand` travels as a small little-endian header followed by
raw float64 arrays, decoded zero-copy with ``numpy.frombuffer``. Joint names travel as a
*layout id* (64-bit BLAKE2b of the names); a publisher sends the names inline on its first frame
and periodically after (see :class:`LayoutAnnouncer`), and the Ares layout is known to everyone.
The semantics follow ROS ``sensor_msgs/JointState``: names, positions (rad), optional velocities.

Commands, replies, events and results are JSON objects validated by the pydantic models of
:mod:`shared.messages`; :func:`encode_message` and :func:`decode_message` are the only way in and out.

Every payload says what it is in its Zenoh encoding, so generic Zenoh tools can tell JSON from
binary: :data:`JOINT_FRAME_ENCODING` (``application/vnd.ares.joint-frame``, Zenoh carries a name it
does not predefine as itself) for joint frames, :func:`json_encoding` (``application/json;<Schema>``,
the schema named as in ``shared/schemas/``) for messages. Publishers set them once, at declaration.

Usage::

    payload = encode_joint_state(JointState(names, positions, stamp=sim_time, seq=i, stream="ares"))
    state = decode_joint_state(sample.payload.to_bytes())
"""

from __future__ import annotations

import hashlib
import struct
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
import zenoh
from pydantic import BaseModel, ValidationError

from shared import limits
from shared.jsonmodel import format_validation_error

MAGIC = b"AJ"
VERSION = 1
KIND_STATE = 0
KIND_COMMAND = 1
FLAG_VELOCITIES = 1
FLAG_NAMES = 2
FLAG_GAINS = 4
# magic, version, kind, flags, pad, count, seq, stamp, layout id, source frame
_HEADER = struct.Struct("<2sBBBxHqdQq")
HEADER = _HEADER  # public for block decoders that must not redefine the layout (shared.streams)
_U8 = struct.Struct("<B")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
MAX_JOINTS = limits.MAX_JOINTS
#: The Zenoh encoding of a binary joint frame (state or command), this module's format.
JOINT_FRAME_ENCODING = zenoh.Encoding("application/vnd.ares.joint-frame")


class CodecError(ValueError):
    """A payload that cannot be decoded; the message says what is wrong with it, ``code`` names
    the kind of fault for error reports and counters."""

    code = "decode"


class UnknownLayoutError(CodecError):
    """A frame whose layout id has not been announced yet (names not known)."""

    code = "unknown_layout"


class NonFiniteError(CodecError):
    """A frame with NaN or infinite positions, velocities, gains or time stamp."""

    code = "nan"


class BadValueError(CodecError):
    """A joint position outside ±limits.MAX_ABS_POSITION."""

    code = "bad_value"


class BadTimeError(CodecError):
    """A time stamp outside [0, limits.MAX_TIME_S] seconds."""

    code = "bad_time"


class BadSeqError(CodecError):
    """A sequence number outside [0, limits.MAX_SEQ]."""

    code = "bad_seq"


class TooLargeError(CodecError):
    """A payload, name or list longer than shared.limits allows."""

    code = "too_large"


class TooDeepError(CodecError):
    """A JSON payload nested deeper than limits.MAX_JSON_DEPTH."""

    code = "too_deep"


def layout_id(names: Sequence[str]) -> int:
    """Stable 64-bit id of an ordered list of joint names."""
    digest = hashlib.blake2b("\n".join(names).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


class LayoutRegistry:
    """Known joint-name layouts by id (thread-safe; filled by inline names and by registration).

    Bounded: at most ``max_layouts`` announced layouts are kept, the least recently used forgotten
    first (a publisher announces its names again about once a second); pinned ones (the robot's,
    registered with ``pin=True``) never are.
    """

    def __init__(self, max_layouts: int = limits.MAX_LAYOUTS) -> None:
        self.max_layouts = max_layouts
        self._names: OrderedDict[int, tuple[str, ...]] = OrderedDict()
        self._pinned: dict[int, tuple[str, ...]] = {}
        self._lock = threading.Lock()
        self.evicted = 0

    def register(self, names: Sequence[str], *, pin: bool = False) -> int:
        names = tuple(names)
        check_names(names)
        lid = layout_id(names)
        with self._lock:
            if pin:
                self._pinned[lid] = names
                self._names.pop(lid, None)
            elif lid not in self._pinned:
                self._names[lid] = names
                self._names.move_to_end(lid)
                while len(self._names) > self.max_layouts:
                    self._names.popitem(last=False)
                    self.evicted += 1
        return lid

    def names(self, lid: int) -> tuple[str, ...]:
        names = self._pinned.get(lid)
        if names is not None:
            return names
        with self._lock:
            names = self._names.get(lid)
            if names is not None:
                self._names.move_to_end(lid)
                return names
        raise UnknownLayoutError(f"unknown joint layout {lid:016x}: its names have not been announced")

    def __contains__(self, lid: int) -> bool:
        return lid in self._pinned or lid in self._names

    def __len__(self) -> int:
        return len(self._pinned) + len(self._names)


def check_names(names: Sequence[str]) -> None:
    """Joint names: unique, at most limits.MAX_JOINTS of them, each 1..MAX_NAME_CHARS characters."""
    if len(names) > MAX_JOINTS:
        raise TooLargeError(f"at most {MAX_JOINTS} joints per frame, got {len(names)}")
    if len(set(names)) != len(names):
        raise CodecError("joint names must be unique")
    for name in names:
        if not 0 < len(name) <= limits.MAX_NAME_CHARS:
            raise TooLargeError(f"joint name {limits.shown(name)} must have 1 to {limits.MAX_NAME_CHARS} characters")


#: Process-wide registry; shared.ares registers the robot's layout on import.
LAYOUTS = LayoutRegistry()


@dataclass(slots=True)
class JointState:
    """Positions (rad) of named joints at a time, like ROS sensor_msgs/JointState."""

    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray | None = None
    stamp: float = 0.0  # sim time or source time, seconds
    seq: int = 0
    stream: str = ""
    source: str = ""  # e.g. the mocap file a replayed frame came from
    frame: int = -1  # frame number in the source, -1 if none

    @property
    def layout(self) -> int:
        return layout_id(self.names)


@dataclass(slots=True)
class JointCommand:
    """Position targets (rad) for any subset of joints, with optional per-joint gains."""

    names: tuple[str, ...]
    positions: np.ndarray
    kp: np.ndarray | None = None
    stamp: float = 0.0
    seq: int = 0
    stream: str = ""
    source: str = ""
    frame: int = -1


@dataclass
class LayoutAnnouncer:
    """Decides when a publisher sends names inline: the first frame, then every ``every`` frames."""

    every: int = 100
    _sent: dict[int, int] = field(default_factory=dict)

    def __call__(self, lid: int) -> bool:
        count = self._sent.get(lid, 0)
        self._sent[lid] = count + 1
        return count % self.every == 0


def encode_joint_state(state: JointState, *, names_inline: bool = True) -> bytes:
    return _encode(KIND_STATE, state.names, state.positions, state.velocities, state.stamp, state.seq,
                   state.stream, state.source, state.frame, names_inline, FLAG_VELOCITIES)


def encode_joint_command(cmd: JointCommand, *, names_inline: bool = True) -> bytes:
    return _encode(KIND_COMMAND, cmd.names, cmd.positions, cmd.kp, cmd.stamp, cmd.seq,
                   cmd.stream, cmd.source, cmd.frame, names_inline, FLAG_GAINS)


def decode_joint_state(payload: bytes | memoryview, registry: LayoutRegistry = LAYOUTS,
                       *, allow_nonfinite: bool = False) -> JointState:
    kind, names, pos, extra, stamp, seq, stream, source, frame = _decode(payload, registry, allow_nonfinite)
    if kind != KIND_STATE:
        raise CodecError("payload is a joint command, not a joint state")
    return JointState(names, pos, extra, stamp, seq, stream, source, frame)


def decode_joint_command(payload: bytes | memoryview, registry: LayoutRegistry = LAYOUTS,
                         *, allow_nonfinite: bool = False) -> JointCommand:
    kind, names, pos, extra, stamp, seq, stream, source, frame = _decode(payload, registry, allow_nonfinite)
    if kind != KIND_COMMAND:
        raise CodecError("payload is a joint state, not a joint command")
    return JointCommand(names, pos, extra, stamp, seq, stream, source, frame)


def _encode(kind: int, names: Sequence[str], positions: np.ndarray, extra: np.ndarray | None,
            stamp: float, seq: int, stream: str, source: str, frame: int, names_inline: bool,
            extra_flag: int) -> bytes:
    pos = np.ascontiguousarray(positions, dtype="<f8")
    n = len(names)
    if pos.shape != (n,):
        raise CodecError(f"{n} joint names but positions have shape {pos.shape}")
    if n > MAX_JOINTS:
        raise TooLargeError(f"at most {MAX_JOINTS} joints per frame, got {n}")
    _check_header(int(seq), float(stamp))
    flags = 0
    parts: list[bytes] = []
    stream_b, source_b = stream.encode(), source.encode()
    _check_labels(stream_b, source_b)
    parts.append(_U8.pack(len(stream_b)) + stream_b + _U16.pack(len(source_b)) + source_b)
    if names_inline:
        flags |= FLAG_NAMES
        names_b = "\n".join(names).encode()
        parts.append(_U32.pack(len(names_b)) + names_b)
    parts.append(pos.tobytes())
    if extra is not None:
        ext = np.ascontiguousarray(extra, dtype="<f8")
        if ext.shape != (n,):
            raise CodecError(f"{n} joint names but velocities/gains have shape {ext.shape}")
        flags |= extra_flag
        parts.append(ext.tobytes())
    header = _HEADER.pack(MAGIC, VERSION, kind, flags, n, int(seq), float(stamp), layout_id(names), int(frame))
    return header + b"".join(parts)


def _check_header(seq: int, stamp: float) -> None:
    """Sequence number and time stamp of a frame against shared.limits."""
    if not limits.seq_ok(seq):
        raise BadSeqError(f"seq {seq} is outside [0, {limits.MAX_SEQ}]")
    if not limits.time_ok(stamp):
        if not np.isfinite(stamp):
            raise NonFiniteError(f"non-finite time stamp {stamp}")
        raise BadTimeError(f"time stamp {stamp!r} s is outside [0, {limits.MAX_TIME_S:.0f}] s")


def _check_labels(stream_b: bytes, source_b: bytes) -> None:
    if len(stream_b) > limits.MAX_NAME_CHARS or len(source_b) > limits.MAX_SOURCE_BYTES:
        raise TooLargeError(f"stream name (≤ {limits.MAX_NAME_CHARS} bytes, got {len(stream_b)}) or source "
                            f"(≤ {limits.MAX_SOURCE_BYTES} bytes, got {len(source_b)}) too long")


def _check_magic(magic: bytes, version: int) -> None:
    if magic != MAGIC:
        raise CodecError(f"not a joint frame (magic {bytes(magic)!r}, expected {MAGIC!r})")
    if version != VERSION:
        raise CodecError(f"unsupported joint frame version {version} (this build reads {VERSION})")


def frame_offsets(payload: bytes) -> tuple[int, int, int, int, int]:
    """(layout id, flags, joint count, positions offset, expected size) of a joint-state payload.

    Walks the variable-length header without decoding strings or arrays, for decoders that read
    many frames of one layout at once (shared.streams); raises CodecError like the full decoder.
    """
    size = len(payload)
    if size < _HEADER.size + 3:
        raise CodecError(f"payload of {size} bytes is shorter than a joint frame header ({_HEADER.size + 3} bytes)")
    magic, version, kind, flags, n, _seq, _stamp, lid, _frame = _HEADER.unpack_from(payload, 0)
    _check_magic(magic, version)
    if kind != KIND_STATE:
        raise CodecError(f"joint frame kind {kind} is not a joint state")
    if n > MAX_JOINTS:
        raise TooLargeError(f"at most {MAX_JOINTS} joints per frame, got {n}")
    start = _HEADER.size + 1
    off = start + payload[_HEADER.size]
    if off + 2 > size:
        raise CodecError("truncated joint frame header (stream name)")
    source_len = int.from_bytes(payload[off:off + 2], "little")
    _check_labels(payload[start:off], payload[off + 2:off + 2 + source_len])
    try:  # the same UTF-8 check as the full decoder, so both accept the same frames
        payload[start:off].decode()
        payload[off + 2:off + 2 + source_len].decode()
    except UnicodeDecodeError as exc:
        raise CodecError(f"truncated or garbled joint frame header: {exc}") from None
    off += 2 + source_len
    if flags & FLAG_NAMES:
        if off + 4 > size:
            raise CodecError("truncated joint frame header (names)")
        off += 4 + int.from_bytes(payload[off:off + 4], "little")
    extra = 2 if flags & (FLAG_VELOCITIES | FLAG_GAINS) else 1
    return lid, flags, n, off, off + 8 * n * extra


def _decode(payload: bytes | memoryview, registry: LayoutRegistry, allow_nonfinite: bool):
    buf = memoryview(payload).cast("B") if not isinstance(payload, bytes) else payload
    size = len(buf)
    if size < _HEADER.size:
        raise CodecError(f"payload of {size} bytes is shorter than the {_HEADER.size}-byte joint frame header")
    magic, version, kind, flags, n, seq, stamp, lid, frame = _HEADER.unpack_from(buf, 0)
    _check_magic(magic, version)
    if kind not in (KIND_STATE, KIND_COMMAND):
        raise CodecError(f"unknown joint frame kind {kind}")
    if n > MAX_JOINTS:
        raise TooLargeError(f"at most {MAX_JOINTS} joints per frame, got {n}")
    _check_header(seq, stamp)
    off = _HEADER.size
    try:
        (ls,) = _U8.unpack_from(buf, off)
        stream_b = bytes(buf[off + 1: off + 1 + ls])
        off += 1 + ls
        (lsrc,) = _U16.unpack_from(buf, off)
        source_b = bytes(buf[off + 2: off + 2 + lsrc])
        off += 2 + lsrc
        _check_labels(stream_b, source_b)
        if off > size:
            raise CodecError("truncated joint frame header (stream name or source)")
        stream, source = stream_b.decode(), source_b.decode()
        if flags & FLAG_NAMES:
            (ln,) = _U32.unpack_from(buf, off)
            if off + 4 + ln > size:
                raise CodecError(f"truncated joint frame: {ln} bytes of names announced, {size - off - 4} left")
            names_text = bytes(buf[off + 4: off + 4 + ln]).decode()
            off += 4 + ln
            names = tuple(names_text.split("\n")) if n else ()
            if len(names) != n:
                raise CodecError(f"header says {n} joints but {len(names)} names are inline")
            if layout_id(names) != lid:
                raise CodecError("inline joint names do not match the frame's layout id")
            if lid not in registry:
                registry.register(names)
            else:
                registry.names(lid)  # a use: keeps an announced layout from being forgotten first
        else:
            names = registry.names(lid)
            if len(names) != n:
                raise CodecError(f"header says {n} joints but layout {lid:016x} has {len(names)}")
    except (struct.error, UnicodeDecodeError) as exc:
        raise CodecError(f"truncated or garbled joint frame header: {exc}") from None
    has_extra = bool(flags & (FLAG_VELOCITIES | FLAG_GAINS))
    need = off + 8 * n * (2 if has_extra else 1)
    if size != need:
        raise CodecError(f"joint frame of {n} joints should be {need} bytes, got {size}")
    pos = np.frombuffer(buf, dtype="<f8", count=n, offset=off)
    extra = np.frombuffer(buf, dtype="<f8", count=n, offset=off + 8 * n) if has_extra else None
    if not allow_nonfinite:
        if not np.isfinite(pos).all():
            cols = np.flatnonzero(~np.isfinite(pos))[:5]
            raise NonFiniteError(f"non-finite positions for joints {[names[i] for i in cols]}{bit_patterns(pos[cols])}")
        if np.abs(pos).max(initial=0.0) > limits.MAX_ABS_POSITION:
            bad = [names[i] for i in np.flatnonzero(np.abs(pos) > limits.MAX_ABS_POSITION)[:5]]
            raise BadValueError(f"positions beyond ±{limits.MAX_ABS_POSITION:g} for joints {bad}")
        if extra is not None and not np.isfinite(extra).all():
            raise NonFiniteError("non-finite velocities or gains")
    return kind, names, pos, extra, stamp, seq, stream, source, frame


def bit_patterns(values: np.ndarray) -> str:
    """`` (bits 7ff8000000000000 …)``: the raw bits of rejected float64 values, for error details. A
    sender's NaN is 7ff8…; ffffffffffffffff is the ``frame`` field (-1) of another frame's header,
    the mark of a payload torn by the transport (docs/classifier-service.md, "Torn frames")."""
    if not len(values):
        return ""
    return " (bits " + " ".join(f"{b:016x}" for b in np.asarray(values, dtype="<f8").view("<u8").tolist()) + ")"


# --------------------------------------------------------------------------------- JSON messages
M = TypeVar("M", bound=BaseModel)


def json_encoding(cls: type[BaseModel]) -> zenoh.Encoding:
    """The Zenoh encoding of a JSON message type: ``application/json;<schema name>``."""
    return zenoh.Encoding.APPLICATION_JSON.with_schema(cls.__name__)


def encode_message(message: BaseModel) -> bytes:
    """JSON bytes of a message model (the wire and MCAP form of every non-joint message)."""
    return message.model_dump_json().encode()


def decode_message(cls: type[M], payload: bytes | str) -> M:
    """Check size and nesting (shared.limits), parse and validate; raises CodecError naming the bad
    field (TooLargeError / TooDeepError before any parsing)."""
    size = len(payload)
    if size > limits.MAX_JSON_BYTES:
        raise TooLargeError(f"{cls.__name__} of {size} bytes is larger than the limit of {limits.MAX_JSON_BYTES} bytes")
    if not limits.json_depth_ok(payload):
        raise TooDeepError(f"{cls.__name__} nests arrays/objects deeper than {limits.MAX_JSON_DEPTH} levels")
    try:
        return cls.model_validate_json(payload)
    except ValidationError as exc:
        raise CodecError(f"invalid {cls.__name__}: {format_validation_error(exc)}") from None


# The robot's own layout is known to every process without an announcement.
from shared import ares as _ares  # noqa: E402,F401  (registers the Ares layout in LAYOUTS)
