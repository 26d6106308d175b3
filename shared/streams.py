"""Per-stream state for consumers of joint streams: batch decoding, layout mapping, stream tracking.

A classifier receives frames of many streams interleaved. Per-frame Python is what limits its
rate, so frames are handled in *blocks*: consecutive payloads of one stream with the same byte
layout are decoded together with numpy (one ``frombuffer`` for the whole block, one column
gather of the DOFs a consumer needs), and a block is checked as a whole for non-finite values,
time going backwards and sequence gaps. Payloads that do not fit the fast path (names inline,
mixed layouts) fall back to :func:`shared.codec.decode_joint_state`, frame by frame, so both
paths accept and reject exactly the same frames.

Usage::

    mapper = LayoutMapper(primitive.dofs)
    block = decode_block(payloads, mapper)         # payloads: list[bytes] of ONE stream, in order
    for bad in block.bad: report(bad.code, bad.detail)
    block.positions   # (T, j) radians, columns in primitive.dofs order
"""

from __future__ import annotations

import json
import math
import struct
from json.encoder import c_make_encoder, encode_basestring_ascii
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from shared import batch_json, codec, limits
from shared.codec import (FLAG_GAINS, FLAG_NAMES, FLAG_VELOCITIES, LAYOUTS, CodecError, frame_offsets,
                           LayoutRegistry, UnknownLayoutError)

# The codec's fixed header; reused (not redefined) so the fast path can never drift from it.
_HEADER: struct.Struct = codec.HEADER
_HDR = _HEADER.size
# Frames share one decode when these header bytes agree (see _uniform): magic, version, kind,
# flags, count (0:8), layout id (24:32) and the stream/source names; seq, stamp, frame vary.


@dataclass(frozen=True, slots=True)
class BadFrames:
    """Frames rejected from a block: why, and how many in a row."""

    code: str  # decode | wrong_width | unknown_layout | missing_joints | nan | bad_time | bad_seq | too_large
    detail: str
    count: int = 1


@dataclass(frozen=True, slots=True)
class LayoutPlan:
    """How to pull a consumer's DOFs out of frames of one layout."""

    layout: int
    names: tuple[str, ...]
    index: np.ndarray | None  # (j,) columns of the consumer's DOFs, None when some are missing
    missing: tuple[str, ...] = ()


class LayoutMapper:
    """Maps a frame layout (joint-name list) to the columns of a fixed DOF list, once per layout id.

    Memory is bounded: at most ``max_layouts`` plans are kept (least recently used dropped).
    """

    def __init__(self, dofs: Sequence[str], registry: LayoutRegistry = LAYOUTS,
                 max_layouts: int = limits.MAX_LAYOUTS) -> None:
        self.dofs = tuple(dofs)
        self.registry = registry
        self.max_layouts = max_layouts
        self._plans: OrderedDict[int, LayoutPlan] = OrderedDict()

    def plan(self, lid: int) -> LayoutPlan:
        """The plan for a layout id; raises UnknownLayoutError if its names were never announced."""
        plan = self._plans.get(lid)
        if plan is not None:
            self._plans.move_to_end(lid)
            return plan
        names = self.registry.names(lid)
        where = {name: i for i, name in enumerate(names)}
        missing = tuple(d for d in self.dofs if d not in where)
        index = None if missing else np.array([where[d] for d in self.dofs], dtype=np.intp)
        plan = LayoutPlan(lid, names, index, missing)
        self._plans[lid] = plan
        if len(self._plans) > self.max_layouts:
            self._plans.popitem(last=False)
        return plan

    def __len__(self) -> int:
        return len(self._plans)


@dataclass(slots=True)
class Block:
    """The good frames of one stream's payloads, in arrival order, plus what was rejected."""

    seq: np.ndarray  # (T,) int64
    stamp: np.ndarray  # (T,) float64, seconds
    positions: np.ndarray  # (T, j) float64 radians, consumer's DOF order
    bad: list[BadFrames] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.seq.shape[0])


class _WidthError(CodecError):
    code = "wrong_width"


def _decode_one(payload: bytes, mapper: LayoutMapper) -> tuple[int, float, np.ndarray]:
    """Slow path: one frame through the codec; raises CodecError subclasses (see decode_block)."""
    _lid, _flags, n, _off, need = frame_offsets(payload)
    if len(payload) != need:
        raise _WidthError(f"frame says {n} joints, which needs {need} bytes, but it has {len(payload)}")
    js = codec.decode_joint_state(payload, mapper.registry)  # checks seq and stamp (shared.limits)
    plan = mapper.plan(js.layout)
    if plan.index is None:
        raise _MissingJoints(plan)
    return js.seq, js.stamp, js.positions[plan.index]


class _MissingJoints(CodecError):
    code = "missing_joints"

    def __init__(self, plan: LayoutPlan) -> None:
        shown = ", ".join(plan.missing[:6]) + (" …" if len(plan.missing) > 6 else "")
        super().__init__(f"layout {plan.layout:016x} ({len(plan.names)} joints) lacks {len(plan.missing)} "
                         f"of this consumer's DOFs: {shown}")


def error_code(exc: CodecError) -> str:
    """The error code of a rejected frame: decode, wrong_width, unknown_layout, missing_joints, nan,
    bad_time, bad_seq or too_large (``exc.code``)."""
    return exc.code


def _uniform(mat: np.ndarray, off: int) -> bool:
    """Whether all rows share the layout-defining bytes (header constants, stream and source names)."""
    first = mat[0]
    return bool((mat[1:, 0:8] == first[0:8]).all() and (mat[1:, 24:32] == first[24:32]).all()
                and (mat[1:, _HDR:off] == first[_HDR:off]).all())


class HeaderCache:
    """A stream's last fast-path frame header, for :func:`decode_single`: a frame whose size and
    layout-defining bytes (those :func:`_uniform` compares: 0:8, the layout id 24:32, the names
    after the fixed header) equal it has the same :func:`~shared.codec.frame_offsets` (which reads
    nothing else), so they are not parsed again. One per stream: streams differ in their names."""

    __slots__ = ("size", "fixed", "lid_bytes", "names", "offsets")

    def __init__(self) -> None:
        self.size = -1
        self.fixed = self.lid_bytes = self.names = b""
        self.offsets: tuple[int, int, int, int, int] = (0, 0, 0, 0, 0)

    def offsets_of(self, payload: bytes) -> tuple[int, int, int, int, int]:
        """frame_offsets(payload), remembered; raises CodecError like it."""
        off = self.offsets[3]
        if (len(payload) == self.size and payload[0:8] == self.fixed and payload[24:32] == self.lid_bytes
                and payload[_HDR:off] == self.names):
            return self.offsets
        offsets = frame_offsets(payload)
        lid, flags, n, off, need = offsets
        if not flags & FLAG_NAMES and need == len(payload):  # only the fast path's headers are remembered
            self.size, self.fixed, self.lid_bytes = len(payload), payload[0:8], payload[24:32]
            self.names, self.offsets = payload[_HDR:off], offsets
        return offsets


def decode_single(payload: bytes, mapper: LayoutMapper,
                  cache: HeaderCache | None = None) -> tuple[int, float, np.ndarray]:
    """One frame -> (seq, stamp, (j,) positions); raises CodecError (code via :func:`error_code`).

    The per-frame twin of :func:`decode_block`, for streams that deliver a frame at a time:
    a few microseconds instead of the block path's fixed numpy overhead. ``cache`` (one per
    stream) skips parsing a header like the stream's last one.
    """
    lid, flags, n, off, need = frame_offsets(payload) if cache is None else cache.offsets_of(payload)
    if flags & FLAG_NAMES or need != len(payload):
        return _decode_one(payload, mapper)
    plan = mapper.plan(lid)
    if plan.index is None:
        raise _MissingJoints(plan)
    pos = np.frombuffer(payload, dtype="<f8", count=n, offset=off)
    _m, _v, _k, _f, _n, seq, stamp, _l, _fr = _HEADER.unpack_from(payload, 0)
    # two reductions instead of isfinite().all() and abs(): a NaN fails both comparisons, so a NaN,
    # an inf, a position beyond shared.limits, a time or a seq out of range go to the codec, which
    # words the rejection
    if not (-limits.MAX_ABS_POSITION <= pos.min() and pos.max() <= limits.MAX_ABS_POSITION
            and 0.0 <= stamp <= limits.MAX_TIME_S and 0 <= seq <= limits.MAX_SEQ) or (
            need > off + 8 * n and not math.isfinite(np.frombuffer(payload, "<f8", n, off + 8 * n).sum())):
        return _decode_one(payload, mapper)  # the codec names the bad joints
    return seq, stamp, pos[plan.index]


def decode_block(payloads: Sequence[bytes], mapper: LayoutMapper) -> Block:
    """Decode the payloads of ONE stream, in order, into the consumer's DOF columns.

    Rejected frames (codes: ``decode``, ``wrong_width``, ``unknown_layout``, ``missing_joints``,
    ``nan``) are left out of the result and listed in ``Block.bad``; the rest keep their order.
    """
    j = len(mapper.dofs)
    seqs: list[np.ndarray] = []
    stamps: list[np.ndarray] = []
    rows: list[np.ndarray] = []
    bad: list[BadFrames] = []

    def reject(code: str, detail: str, count: int = 1) -> None:
        if bad and bad[-1].code == code and bad[-1].detail == detail:
            bad[-1] = BadFrames(code, detail, bad[-1].count + count)
        else:
            bad.append(BadFrames(code, detail, count))

    def slow(run: Sequence[bytes]) -> None:
        for p in run:
            try:
                s, t, q = _decode_one(p, mapper)
            except CodecError as exc:
                reject(error_code(exc), str(exc))
                continue
            seqs.append(np.array([s], dtype=np.int64))
            stamps.append(np.array([t], dtype=np.float64))
            rows.append(q[None, :])

    i, total = 0, len(payloads)
    while i < total:
        # a run: consecutive payloads of the same length (the common case: the whole block)
        size = len(payloads[i])
        k = i + 1
        while k < total and len(payloads[k]) == size:
            k += 1
        run = payloads[i:k]
        i = k
        try:
            lid, flags, n, off, need = frame_offsets(run[0])
        except CodecError:
            slow(run)
            continue
        if flags & FLAG_NAMES or need != size:
            slow(run)  # names to register, or an error the codec words best
            continue
        mat = np.frombuffer(b"".join(run), dtype=np.uint8).reshape(len(run), size)
        if len(run) > 1 and not _uniform(mat, off):
            slow(run)  # mixed layouts or stream names in one run
            continue
        try:
            plan = mapper.plan(lid)
        except UnknownLayoutError as exc:
            reject("unknown_layout", str(exc), len(run))
            continue
        if plan.index is None:
            reject("missing_joints", str(_MissingJoints(plan)), len(run))
            continue
        pos_all = np.ascontiguousarray(mat[:, off:off + 8 * n]).view("<f8")
        seq = np.ascontiguousarray(mat[:, 8:16]).view("<i8").ravel()
        stamp = np.ascontiguousarray(mat[:, 16:24]).view("<f8").ravel()
        # the codec's order: seq, then a non-finite stamp, then a stamp out of range
        bad_seq = (seq < 0) | (seq > limits.MAX_SEQ)
        nan_stamp = ~bad_seq & ~np.isfinite(stamp)
        bad_time = ~bad_seq & ~nan_stamp & ((stamp < 0.0) | (stamp > limits.MAX_TIME_S))
        out = bad_seq | nan_stamp | bad_time
        if out.any():
            for code, mask, what in (("bad_seq", bad_seq, f"seq outside [0, {limits.MAX_SEQ}]"),
                                     ("nan", nan_stamp, "non-finite time stamp"),
                                     ("bad_time", bad_time, f"time stamp outside [0, {limits.MAX_TIME_S:.0f}] s")):
                if mask.any():
                    first = int(np.flatnonzero(mask)[0])
                    reject(code, f"{what} in {int(mask.sum())} frame(s), e.g. seq {int(seq[first])} "
                           f"stamp {float(stamp[first])!r}", int(mask.sum()))
            keep = ~out
            seq, stamp, pos_all, mat = seq[keep], stamp[keep], pos_all[keep], mat[keep]
            if not len(seq):
                continue
        finite = np.isfinite(pos_all).all(axis=1)
        if flags & (FLAG_VELOCITIES | FLAG_GAINS):
            finite &= np.isfinite(np.ascontiguousarray(mat[:, off + 8 * n:off + 16 * n]).view("<f8")).all(axis=1)
        if not finite.all():
            nbad = int((~finite).sum())
            first = int(np.flatnonzero(~finite)[0])
            cols = np.flatnonzero(~np.isfinite(pos_all[first]))[:5]
            what = [plan.names[c] for c in cols] or ["velocities"]
            reject("nan", f"non-finite values in {nbad} frame(s), e.g. seq {int(seq[first])}: {what}"
                   f"{codec.bit_patterns(pos_all[first, cols])}", nbad)
            seq, stamp, pos_all = seq[finite], stamp[finite], pos_all[finite]
        in_range = (np.abs(pos_all) <= limits.MAX_ABS_POSITION).all(axis=1)
        if not in_range.all():  # the codec's order: non-finite first, then out of range
            nbad = int((~in_range).sum())
            first = int(np.flatnonzero(~in_range)[0])
            what = [plan.names[c] for c in np.flatnonzero(np.abs(pos_all[first]) > limits.MAX_ABS_POSITION)[:5]]
            reject("bad_value", f"positions beyond ±{limits.MAX_ABS_POSITION:g} in {nbad} frame(s), "
                   f"e.g. seq {int(seq[first])}: {what}", nbad)
            seq, stamp, pos_all = seq[in_range], stamp[in_range], pos_all[in_range]
        seqs.append(seq)
        stamps.append(stamp)
        rows.append(pos_all[:, plan.index])

    if not rows:
        return Block(np.empty(0, np.int64), np.empty(0), np.empty((0, j)), bad)
    if len(rows) == 1:
        return Block(seqs[0], stamps[0], rows[0], bad)
    return Block(np.concatenate(seqs), np.concatenate(stamps), np.concatenate(rows), bad)


# ------------------------------------------------------------------------------- stream tracking
@dataclass(slots=True)
class StreamState:
    """What a consumer remembers about one stream between blocks (bounded: the classifier's window)."""

    source: str
    stream: str
    recognizer: object = None  # the classifier's per-stream state (shared.recognition.StreamState)
    frames: int = 0  # frames classified since the last reset
    last_seq: int | None = None
    last_stamp: float = -np.inf
    decision: bool = False
    last_seen: float = 0.0  # monotonic seconds
    dropped: int = 0  # frames missing from the sequence numbers
    seq_jumps: int = 0  # forward seq jumps beyond limits.MAX_SEQ_GAP: discontinuities, not losses
    resets: int = 0
    extra: dict = field(default_factory=dict)  # the service's per-stream handles (publishers, encoders)


@dataclass(slots=True)
class Segment:
    """A run of frames with time running forwards; ``reset`` means state was cleared before it."""

    start: int
    stop: int
    reset: bool


def advance(state: StreamState, seq: int, stamp: float) -> tuple[int, bool]:
    """One frame's bookkeeping, the scalar twin of :func:`split_segments`: (missing frames, went
    backwards). A jump beyond limits.MAX_SEQ_GAP counts nothing missing; it adds to ``state.seq_jumps``."""
    if stamp < state.last_stamp:
        return 0, True
    missing, jumped = limits.seq_gap(state.last_seq, seq)
    state.seq_jumps += jumped
    return missing, False


def split_segments(state: StreamState, seq: np.ndarray, stamp: np.ndarray) -> tuple[list[Segment], int]:
    """Split a block where time goes backwards and count frames missing by sequence number.

    Returns the segments and the number of missing frames (gaps ``seq[i] - seq[i-1] - 1 > 0``
    within a segment, and against the previous block). A segment after a backwards step
    restarts numbering: no gap is counted across it. A gap beyond limits.MAX_SEQ_GAP is a
    discontinuity, not a loss (:func:`shared.limits.seq_gap`): it adds to ``state.seq_jumps``.
    """
    T = len(seq)
    if T == 0:
        return [], 0
    prev_stamp = np.concatenate(([state.last_stamp], stamp[:-1]))
    back = np.flatnonzero(stamp < prev_stamp)
    bounds = [0, *back.tolist(), T] if (back.size == 0 or back[0] != 0) else [*back.tolist(), T]
    prev_seq = np.empty(T, dtype=np.int64)
    prev_seq[1:] = seq[:-1]
    prev_seq[0] = seq[0] - 1 if state.last_seq is None else state.last_seq
    gaps = seq - prev_seq - 1
    if back.size:
        gaps[back] = 0
    jumps = gaps > limits.MAX_SEQ_GAP
    state.seq_jumps += int(jumps.sum())
    missing = int(gaps[(gaps > 0) & ~jumps].sum())
    backs = set(back.tolist())
    segments = [Segment(a, b, a in backs) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    return segments, missing


class StreamTable:
    """Per-stream states by key, bounded: at most ``max_streams``; idle streams expire."""

    def __init__(self, max_streams: int = 1024, idle_timeout_s: float = 60.0) -> None:
        self.max_streams = max_streams
        self.idle_timeout_s = idle_timeout_s
        self._states: dict[str, StreamState] = {}

    def get(self, key: str) -> StreamState | None:
        return self._states.get(key)

    def add(self, key: str, state: StreamState) -> bool:
        """Add a new stream; False when the table is full (the caller reports it)."""
        if len(self._states) >= self.max_streams:
            return False
        self._states[key] = state
        return True

    def pop(self, key: str) -> StreamState | None:
        """Forget one stream now (e.g. another replica owns it); returns its state if it had one."""
        return self._states.pop(key, None)

    def expire(self, now: float) -> list[tuple[str, StreamState]]:
        """Forget streams idle for longer than the timeout; returns them (the caller frees their handles)."""
        old = [(k, s) for k, s in self._states.items() if now - s.last_seen > self.idle_timeout_s]
        for k, _ in old:
            del self._states[k]
        return old

    def __len__(self) -> int:
        return len(self._states)

    def values(self):
        return self._states.values()


class ResultEncoder:
    """Cheap JSON for one stream's RecognitionResult / DecisionEvent (same bytes as the pydantic models).

    pydantic's ``model_dump_json`` costs ~5 µs a message; at tens of thousands of results a
    second that is most of a core, so the constant part is formatted once per stream.
    """

    def __init__(self, source: str, stream: str, primitive: str, n: int) -> None:
        head = json.dumps({"source": source, "stream": stream, "primitive": primitive})[:-1]
        self._result = head + ',"seq":%d,"stamp":%r,"probability":%r,"log_likelihood_ratio":%r,' \
            '"decision":%s,"phase":%r,"n":' + str(int(n)) + ',"frames":%d}'
        self._event = head + ',"seq":%d,"stamp":%r,"decision":%s,"probability":%r}'

    def result(self, seq: int, stamp: float, probability: float, llr: float, decision: bool,
               phase: float, frames: int) -> bytes:
        return (self._result % (seq, stamp, probability, llr, "true" if decision else "false", phase,
                                frames)).encode()

    def result_estimates(self, seq: int, stamp: float, probability: float, llr: float, decision: bool,
                         phase: float, frames: int, mixing: list[float] | None, duration_s: float | None) -> bytes:
        """:meth:`result` with the model's estimates (``mixing``, ``duration_s``; None: not probable enough)."""
        body = self._result % (seq, stamp, probability, llr, "true" if decision else "false", phase, frames)
        return (body[:-1] + ',"mixing":' + ("null" if mixing is None else to_json(mixing))
                + ',"duration_s":' + ("null" if duration_s is None else repr(duration_s)) + "}").encode()

    def event(self, seq: int, stamp: float, decision: bool, probability: float) -> bytes:
        return (self._event % (seq, stamp, "true" if decision else "false", probability)).encode()



def _no_default(value: object) -> object:
    raise TypeError(f"not JSON: {type(value).__name__}")


# Compact JSON through the C encoder, made once (json.dumps builds one per call, a few µs), never
# NaN/Infinity (pydantic would reject them: a bug must not ship).
_C_JSON = c_make_encoder(None, _no_default, encode_basestring_ascii, None, ":", ",", False, False, False)


def to_json(value: object) -> str:
    """Compact JSON of lists/dicts of numbers, bools, None and strings; ValueError on NaN or infinity."""
    return "".join(_C_JSON(value, 0))


class BatchEncoder:
    """One stream's :class:`~shared.messages.RecognitionBatch` messages (decodes equal to the
    pydantic model, tested), numbering them 1, 2, 3, … (``counter``).

    The head (source, stream, instance, model, primitives) is formatted once; the body is written
    by compiled code (:func:`shared.batch_json.write_body`: the bytes of ``json.dumps``, no
    Python per value), and a run longer than ``rows_per_message`` goes out as several messages, so
    none exceeds ``limits.MAX_JSON_BYTES``.
    """

    def __init__(self, source: str, stream: str, instance: str, model: str, primitives: Sequence[str],
                 adverbs: Sequence[int] | None = None) -> None:
        self.primitives = tuple(primitives)
        self.adverbs = None if adverbs is None else tuple(int(a) for a in adverbs)
        head = json.dumps({"source": source, "stream": stream, "instance": instance, "model": model,
                           "primitives": list(self.primitives)}, separators=(",", ":"))[:-1] + ","
        k = len(self.primitives)
        smax = max(self.adverbs or (0,))
        per_frame = 60 + k * (100 + 25 * smax)  # bytes a frame takes at most, roughly
        self.rows_per_message = max(1, min(limits.MAX_BATCH_FRAMES, (limits.MAX_JSON_BYTES // 2) // per_frame))
        self.head = head.encode()
        self.start = len(self.head)
        #: the message being written: the head once, then each body over the last
        self.buffer = np.zeros(self.start + batch_json.max_body_bytes(1, k, smax), dtype=np.uint8)
        self.buffer[:self.start] = np.frombuffer(self.head, dtype=np.uint8)
        self.counter = 0  # messages sent so far

    def room(self, frames: int, adverbs: int) -> np.ndarray:
        """The buffer, grown to hold a body of ``frames`` frames with ``adverbs`` mixing values each."""
        need = self.start + batch_json.max_body_bytes(frames, len(self.primitives), adverbs)
        if self.buffer.shape[0] < need:
            grown = np.zeros(need, dtype=np.uint8)
            grown[:self.start] = self.buffer[:self.start]
            self.buffer = grown
        return self.buffer

    def sizes(self, mixing: np.ndarray) -> np.ndarray:
        """Each primitive's count of mixing values: its adverbs, or all of ``mixing``'s (T, k, S) columns."""
        k, s = mixing.shape[1], mixing.shape[2]
        if self.adverbs is None:
            return np.full(k, s, dtype=np.int64)
        if len(self.adverbs) != k or max(self.adverbs) > s:
            raise ValueError(f"mixing of shape {mixing.shape} does not hold the adverbs {self.adverbs}")
        return np.array(self.adverbs, dtype=np.int64)

    def encode(self, seq: np.ndarray, stamp: np.ndarray, frames: np.ndarray, probability: np.ndarray,
               log_likelihood_ratio: np.ndarray, decision: np.ndarray, phase: np.ndarray,
               mixing: np.ndarray | None = None, duration: np.ndarray | None = None) -> list[bytes]:
        """Messages for T frames: ``seq``, ``stamp``, ``frames`` (T,), the rest (T, k); ``mixing``
        (T, k, ≥ S) and ``duration`` (T, k) with NaN where the model has no estimate (both null
        there). Values must be finite (else ValueError: the caller withholds the batch)."""
        seq = np.ascontiguousarray(seq, dtype=np.int64)
        stamp = np.ascontiguousarray(stamp, dtype=np.float64)
        frames = np.ascontiguousarray(frames, dtype=np.int64)
        probability = np.ascontiguousarray(probability, dtype=np.float64)
        llr = np.ascontiguousarray(log_likelihood_ratio, dtype=np.float64)
        decision = np.ascontiguousarray(decision, dtype=np.bool_)
        phase = np.ascontiguousarray(phase, dtype=np.float64)
        t, k = probability.shape
        if not (seq.shape == stamp.shape == frames.shape == (t,) and k == len(self.primitives)
                and llr.shape == decision.shape == phase.shape == (t, k)):
            raise ValueError(f"a batch of {t} frames of {len(self.primitives)} primitives needs (T,) and (T, k) "
                             f"arrays, got {seq.shape}, {stamp.shape}, {frames.shape}, {probability.shape}, "
                             f"{llr.shape}, {decision.shape}, {phase.shape}")
        estimates = 0
        if mixing is None:
            mixing, sizes = _NO_MIXING, _NO_SIZES
        else:
            mixing = np.ascontiguousarray(mixing, dtype=np.float64)
            sizes = self.sizes(mixing)
            estimates |= batch_json.MIXING
        if duration is None:
            duration = _NO_DURATION
        else:
            duration = np.ascontiguousarray(duration, dtype=np.float64)
            estimates |= batch_json.DURATION
        if (estimates & batch_json.MIXING and mixing.shape[:2] != (t, k)) or (
                estimates & batch_json.DURATION and duration.shape != (t, k)):
            raise ValueError(f"estimates of shapes {mixing.shape} and {duration.shape} for {t} frames of {k} primitives")
        out = []
        step = self.rows_per_message
        adverbs = int(sizes.max()) if sizes.size else 0
        for a in range(0, t, step):
            b = min(a + step, t)
            buffer = self.room(b - a, adverbs)
            end = batch_json.write_body(buffer, self.start, self.counter + 1, seq[a:b], stamp[a:b], frames[a:b],
                                        probability[a:b], llr[a:b], decision[a:b], phase[a:b],
                                        mixing[a:b] if estimates & batch_json.MIXING else mixing, sizes,
                                        duration[a:b] if estimates & batch_json.DURATION else duration, estimates)
            if end < 0:
                raise ValueError("a stamp, probability, log-likelihood ratio or phase is not finite: not JSON")
            self.counter += 1
            out.append(buffer[:end].tobytes())
        return out


    def encode_common(self, seq: int, stamp: float, frame: int, probability: np.ndarray, log_likelihood_ratio: np.ndarray,
                      decision: np.ndarray, phase: np.ndarray, mixing: np.ndarray | None, duration: np.ndarray | None,
                      previous: np.ndarray) -> bytes | None:
        """The message of one frame ((1, k) arrays, ``mixing`` (1, k, ≥ S)) if it is the common one (values
        finite, every decision as in ``previous`` (k,)): :meth:`encode`'s bytes, counted; else None
        (nothing counted: the caller takes the general path)."""
        estimates = (0 if mixing is None else batch_json.MIXING) | (0 if duration is None else batch_json.DURATION)
        sizes = _NO_SIZES if mixing is None else self.sizes(mixing)
        end = batch_json.write_common_frame(self.room(1, int(sizes.max()) if sizes.size else 0), self.start,
                                            self.counter + 1, seq, stamp, frame, probability, log_likelihood_ratio,
                                            decision, phase, _NO_MIXING if mixing is None else mixing, sizes,
                                            _NO_DURATION if duration is None else duration, estimates, previous)
        if not end:
            return None
        self.counter += 1
        return self.buffer[:end].tobytes()


_NO_MIXING = np.zeros((0, 0, 0))
_NO_SIZES = np.zeros(0, dtype=np.int64)
_NO_DURATION = np.zeros((0, 0))
