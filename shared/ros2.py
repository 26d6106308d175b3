"""ROS 2 ``sensor_msgs/msg/JointState`` as ROS users and rosbag2 expect it: CDR bytes and the
``ros2msg`` definition, for MCAP (the recorder) and for the bus (``ares sim --ros-key``).

The definition text comes from rosbags' typestore (ROS 2 Jazzy), not a copy of it here. Frames are
serialized by :class:`JointStateCdr`, which caches each joint layout's name block and copies the
arrays straight from numpy: the generic serializer takes 65–110 µs for a 132-joint frame, this
3–7 µs (the shared 2-core machine, load average 3–4.5).
Tests check its bytes are rosbags' ``serialize_cdr`` output and that mcap-ros2-support decodes them.

Field meaning (ROS): ``header.stamp`` the frame's time (here the sim or mocap clock, as ROS's
``use_sim_time`` would have it), ``name`` joint (here: DOF) names, ``position`` rad, ``velocity``
rad/s, ``effort`` N·m — empty when not measured, which the message allows.

Usage::

    cdr = JointStateCdr()
    payload = cdr.encode(state.stamp, state.names, state.positions, state.velocities)
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import zenoh

JOINT_STATE = "sensor_msgs/msg/JointState"
SCHEMA_ENCODING = "ros2msg"  # MCAP schema encoding of a ROS 2 .msg definition
MESSAGE_ENCODING = "cdr"
#: The Zenoh encoding of a JointState published as CDR (``ares sim --ros-key``).
ZENOH_ENCODING = zenoh.Encoding.APPLICATION_CDR.with_schema(JOINT_STATE)
_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation header: plain CDR, little endian
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_EMPTY = np.empty(0)


@lru_cache(maxsize=None)
def definition(type_name: str = JOINT_STATE) -> bytes:
    """The ``ros2msg`` definition of a ROS 2 type with its dependencies, as rosbag2 writes it into MCAP."""
    text, _ = _typestore().generate_msgdef(type_name, ros_version=2)
    return text.encode()


@lru_cache(maxsize=None)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def decode_joint_state(data: bytes) -> tuple[float, tuple[str, ...], np.ndarray, np.ndarray]:
    """(stamp s, names, positions, velocities) of a CDR JointState, by rosbags' deserializer (for
    reading recordings back; raises ValueError when the bytes are not one)."""
    try:
        msg = _typestore().deserialize_cdr(bytes(data), JOINT_STATE)
    except Exception as exc:  # rosbags raises its own error types for truncated or garbled CDR
        raise ValueError(f"not a CDR {JOINT_STATE}: {exc}") from None
    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    return stamp, tuple(msg.name), np.asarray(msg.position, dtype=np.float64), np.asarray(msg.velocity, dtype=np.float64)


def stamp_parts(seconds: float) -> tuple[int, int]:
    """``builtin_interfaces/Time`` (sec, nanosec) of a time in seconds (nanosec in [0, 1e9))."""
    if not math.isfinite(seconds):
        raise ValueError(f"stamp must be finite, got {seconds}")
    ns = round(seconds * 1e9)
    sec, nanosec = divmod(ns, 1_000_000_000)
    return sec, nanosec


class JointStateCdr:
    """Serializes JointState frames; remembers each layout's names (by identity, like the codec's registry)."""

    def __init__(self, frame_id: str = "") -> None:
        head = _CDR_LE + b"\0" * _STAMP.size
        self._head = bytearray(head + _string(frame_id, len(head) - 4))
        self._names: dict[int, tuple[tuple[str, ...], bytes]] = {}

    def _name_block(self, names: Sequence[str]) -> bytes:
        """The ``name`` sequence, padded from where the header ends; built once per layout."""
        hit = self._names.get(id(names))
        if hit is not None and hit[0] is names:
            return hit[1]
        start = len(self._head) - 4
        block = bytearray(b"\0" * (_align(start, 4) - start))
        block += _U32.pack(len(names))
        for name in names:
            block += _string(name, start + len(block))
        if len(self._names) > 64:
            self._names.clear()
        self._names[id(names)] = (names, bytes(block))
        return bytes(block)

    def encode(self, stamp: float, names: Sequence[str], positions: np.ndarray, velocities: np.ndarray | None = None,
               effort: np.ndarray | None = None) -> bytes:
        sec, nanosec = stamp_parts(stamp)
        head = self._head
        _STAMP.pack_into(head, 4, sec, nanosec)
        parts = [bytes(head), self._name_block(names)]
        offset = len(head) + len(parts[1]) - 4  # CDR alignment counts from after the encapsulation header
        for values in (positions, velocities, effort):
            values = _EMPTY if values is None else np.ascontiguousarray(values, dtype="<f8")
            pad = _align(offset, 4) - offset
            count = _U32.pack(values.shape[0])
            offset += pad + 4
            pad8 = _align(offset, 8) - offset if values.shape[0] else 0
            parts.append(b"\0" * pad + count + b"\0" * pad8)
            parts.append(values.tobytes())
            offset += pad8 + 8 * values.shape[0]
        return b"".join(parts)

    def encode_rows(self, stamps: np.ndarray, names: Sequence[str], positions: np.ndarray,
                    velocities: np.ndarray | None = None) -> np.ndarray:
        """k frames of one layout at once: a (k, size) uint8 array whose row i is
        ``encode(stamps[i], names, positions[i], velocities[i])`` (tested byte for byte). Only the
        stamp and the arrays differ between frames of a layout, so the first frame is the template."""
        k, n = positions.shape
        template = np.frombuffer(self.encode(float(stamps[0]), names, positions[0],
                                             None if velocities is None else velocities[0]), np.uint8)
        rows = np.empty((k, template.size), np.uint8)
        rows[:] = template
        ns = np.round(np.asarray(stamps, dtype=np.float64) * 1e9).astype(np.int64)
        sec, nanosec = np.divmod(ns, 1_000_000_000)
        rows[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(k, 4)
        rows[:, 8:12] = nanosec.astype("<u4").view(np.uint8).reshape(k, 4)
        # where encode() put the arrays: effort (empty) is the last 4 bytes; velocities (8n, after
        # their count and padding to 8) before it, positions likewise before those
        end = template.size - 4
        if velocities is not None and n:
            rows[:, end - 8 * n:end] = np.ascontiguousarray(velocities, dtype="<f8").view(np.uint8).reshape(k, 8 * n)
            end -= 8 * n + 8  # the velocities' count and padding (an 8-aligned end is followed by count + pad4)
        else:
            end -= 4  # the empty velocity sequence's count
        if n:
            rows[:, end - 8 * n:end] = np.ascontiguousarray(positions, dtype="<f8").view(np.uint8).reshape(k, 8 * n)
        return rows


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


def _string(text: str, offset: int) -> bytes:
    """A CDR string at ``offset`` (from after the encapsulation header): padding, length with NUL, bytes, NUL."""
    data = text.encode() + b"\0"
    pad = _align(offset, 4) - offset
    return b"\0" * pad + _U32.pack(len(data)) + data
