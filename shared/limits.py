"""Limits on untrusted input, in one place: every payload, name, time and sequence number that
arrives over the bus is checked against these at the boundary (the decoder or the request parser),
and anything outside is rejected with a reason and counted (docs/reliability.md says why each is
what it is).

Usage::

    from shared import limits
    limits.check_time(stamp, "stamp")          # raises ValueError unless 0 <= stamp <= MAX_TIME_S
    text = limits.clip(detail)                 # at most MAX_DETAIL_CHARS, says how much was cut
    limits.check_json(payload)                 # raises ValueError: too big or nested too deep
    missing, jumped = limits.seq_gap(last, seq)
"""

from __future__ import annotations

import math
import re
from collections import OrderedDict

import numpy as np

#: Names: primitives, robots, streams, sources of a key, services; each one key chunk.
MAX_NAME_CHARS = 64
#: Request ids and service instance names (``host-pid`` by default).
MAX_ID_CHARS = 128
#: The source of a joint frame (e.g. the mocap file it came from), UTF-8 bytes.
MAX_SOURCE_BYTES = 256
#: A key expression carried in a message (ErrorReport.key).
MAX_KEY_CHARS = 512
#: Free text that travels or is echoed: reasons, details, log lines of rejected input.
MAX_DETAIL_CHARS = 1000
#: One JSON message on the bus (requests, replies, events, results, reports).
MAX_JSON_BYTES = 1 << 20
#: One Zenoh message of any kind: the transport drops bigger ones before a service sees them
#: (``transport/link/rx/max_message_size``; the largest real message, a 4096-joint frame with its
#: names, is ~330 kB).
MAX_MESSAGE_BYTES = 2 << 20
#: Arrays and objects nested in one JSON message (the deepest message, Prediction, has 3).
MAX_JSON_DEPTH = 32
#: Mixing parameters (adverb values) in a request or an event (the primitives have 3).
MAX_PARAMS = 64
#: Primitives in one combined recognition message (RecognitionBatch): one recognizer process's vocabulary.
MAX_BATCH_PRIMITIVES = 64
#: Frames in one combined recognition message; a longer run of a stream goes out as several messages.
MAX_BATCH_FRAMES = 256
#: Joints in one binary joint frame (Ares has 132 DOF).
MAX_JOINTS = 4096
#: Times in seconds (sim time, source time, wall time): finite and in [0, MAX_TIME_S]. 2^33 s is
#: 272 years of sim time, or the year 2242 as wall time; in ns it still fits an int64 (and MCAP's uint64).
MAX_TIME_S = float(2**33)
#: Joint positions (rad, or m for a slide): |q| <= MAX_ABS_POSITION. No joint turns 159 times; a value
#: beyond is garbage, and once inside a recognizer's state (squares near 1e308) it would poison every
#: later frame of its stream (found by benchmarks/fuzz.py: NaN results ever after).
MAX_ABS_POSITION = 1e3
#: Sequence numbers: in [0, MAX_SEQ], so they are exact in JSON (float64) and in int64 arithmetic.
MAX_SEQ = 2**53 - 1
#: A forward jump in a stream's sequence numbers larger than this is a discontinuity (a restarted
#: or foreign publisher), counted as a jump, not as that many lost frames.
MAX_SEQ_GAP = 100_000
#: Joint layouts (name lists) a process remembers; least recently used are forgotten first, the
#: robot's own layout never.
MAX_LAYOUTS = 64
#: Distinct keys whose state the recorder keeps (seq gap tracking, key kinds); LRU beyond.
MAX_TRACKED_KEYS = 4096
#: Joint streams the Rerun view draws (robots and mocap); more are recorded into MCAP only.
MAX_RERUN_STREAMS = 32

_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_BRACKET_STEP = np.zeros(256, dtype=np.int8)
_BRACKET_STEP[[0x5B, 0x7B]] = 1  # [ {
_BRACKET_STEP[[0x5D, 0x7D]] = -1  # ] }


def clip(text: str, limit: int = MAX_DETAIL_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how long it was (never echo a payload whole)."""
    if len(text) <= limit:
        return text
    note = f"… ({len(text)} chars)"
    return text[:max(0, limit - len(note))] + note


def shown(value: object, limit: int = MAX_NAME_CHARS) -> str:
    """``repr(value)`` clipped for an error message (a 10 MB name is shown as its first characters)."""
    text = repr(value) if not isinstance(value, str) or len(value) <= limit else repr(value[:limit]) + f"…({len(value)} chars)"
    return clip(text, 2 * limit + 32)


def time_ok(t: float) -> bool:
    return math.isfinite(t) and 0.0 <= t <= MAX_TIME_S


def check_time(t: float, what: str = "time") -> float:
    """``t`` as a float if it is a valid time in seconds, else ValueError naming ``what``."""
    t = float(t)
    if not time_ok(t):
        raise ValueError(f"{what} {t!r} s is not a time in [0, {MAX_TIME_S:.0f}] s")
    return t


def seq_ok(seq: int) -> bool:
    return 0 <= seq <= MAX_SEQ


def seq_gap(last: int | None, seq: int) -> tuple[int, bool]:
    """(frames missing between ``last`` and ``seq``, whether it was a jump beyond MAX_SEQ_GAP).

    A stream's seq is meant to go up by one a frame: a step of k > 1 means k − 1 frames were lost,
    unless k − 1 > MAX_SEQ_GAP, which no loss explains (a publisher restarted, or a foreign one):
    then nothing is counted as lost and the jump is reported instead. Going back counts nothing.
    """
    if last is None or seq <= last + 1:
        return 0, False
    missing = seq - last - 1
    if missing > MAX_SEQ_GAP:
        return 0, True
    return missing, False


def json_depth_ok(payload: bytes | str, limit: int = MAX_JSON_DEPTH) -> bool:
    """Whether no array/object nests deeper than ``limit`` (brackets inside strings do not count).

    Cheap for every real message: a payload with at most ``limit`` opening brackets in all cannot
    nest deeper; only one with more is measured (strings blanked by a regex, depth by a cumulative
    sum: C speed, ~2 ms a MiB).
    """
    data = payload.encode() if isinstance(payload, str) else bytes(payload)
    if data.count(b"[") + data.count(b"{") <= limit:
        return True
    arr = np.frombuffer(_JSON_STRING.sub(b'""', data), dtype=np.uint8)
    return int(np.cumsum(_BRACKET_STEP[arr], dtype=np.int32).max(initial=0)) <= limit


def check_json(payload: bytes | str) -> None:
    """Raise ValueError when a JSON payload is larger than MAX_JSON_BYTES or nests deeper than
    MAX_JSON_DEPTH; checked before any parser sees it."""
    size = len(payload.encode() if isinstance(payload, str) else payload)
    if size > MAX_JSON_BYTES:
        raise ValueError(f"JSON message of {size} bytes is larger than the limit of {MAX_JSON_BYTES} bytes")
    if not json_depth_ok(payload):
        raise ValueError(f"JSON message nests arrays/objects deeper than {MAX_JSON_DEPTH} levels")


class BoundedDict(OrderedDict):
    """A dict of at most ``maxlen`` entries that forgets the least recently set or read first (for
    per-key state fed by untrusted keys). Not thread-safe: one owner thread, as for a plain dict."""

    def __init__(self, maxlen: int) -> None:
        super().__init__()
        self.maxlen = maxlen
        self.evicted = 0

    def __getitem__(self, key):
        value = super().__getitem__(key)
        self.move_to_end(key)
        return value

    def get(self, key, default=None):
        if key in self:
            return self[key]
        return default

    def __setitem__(self, key, value) -> None:
        super().__setitem__(key, value)
        self.move_to_end(key)
        while len(self) > self.maxlen:
            self.popitem(last=False)
            self.evicted += 1
