"""The classifier's one-frame path in one compiled call (issue 12: the 1 kHz latency path).

At a frame every millisecond, the service's cost is cold Python, not the recognition kernel
(docs/classifier-service.md, "Profile of the per-frame path"): decoding the frame, gathering its
columns, the recognizers' wrappers, the checks of their results and the message's floats took
most of a frame's ~200 µs. :func:`frame_step` does all of that in one numba call, from the
payload's bytes, for a vocabulary whose recognizers are each one tracking filter
(:meth:`~services.classifier.vocabulary.Vocabulary.one_step_filters`):

1. the frame's header is the stream's last one (the bytes :class:`shared.streams.HeaderCache`
   compares: size, magic to count, layout id, the names after the fixed header), its seq and
   stamp are in range, and every position (and velocity, if any) is finite and within
   ``limits.MAX_ABS_POSITION``: the same tests as :func:`shared.streams.decode_single`'s fast path,
   so the frames it takes are exactly those ``decode_single`` would decode without the codec;
2. the frame follows the last one (seq + 1, time not going back), so no bookkeeping is due;
3. each filter's step (``tracking_kernels.step``) on its columns, its results put in the
   vocabulary's order, as :meth:`~services.classifier.vocabulary.Vocabulary.push` merges them;
4. the results are finite and no decision changed, so the frame's combined message is the common
   one, written then and there (:func:`shared.batch_json.write_body`, as BatchEncoder writes it).

Where a test fails it says which (``DECODE``: nothing done, decode it the usual way; ``FOLLOW``:
decoded, not stepped, do the bookkeeping first; ``GENERAL``: stepped, publish through the general
path), so every frame the compiled path does not finish goes through the same Python as before:
the messages are the same bytes either way (tests/services/test_classifier_compiled.py).

The filters' arrays are concatenated, once per vocabulary (:class:`CompiledVocabulary`) and once
per stream (:class:`CompiledStream`, whose recognizers' states become views into its buffers, so
the Python path and the compiled one step the same state), so a call passes a fixed few arrays
whatever the number of filters.
"""

from __future__ import annotations

import struct

import numba
import numpy as np

from shared import codec, limits
from shared.batch_json import DURATION, MIXING, write_body
from shared.codec import LayoutRegistry
from shared.recognition import tracking_kernels as K
from shared.streams import BatchEncoder, HeaderCache, LayoutMapper, LayoutPlan
from services.classifier.vocabulary import Combined

# The codec's fixed header, by its own format (never restated): seq and stamp at these offsets.
_FORMAT = codec.HEADER.format
if _FORMAT != "<2sBBBxHqdQq":  # frame_step reads the bytes itself
    raise ImportError(f"the joint frame header changed ({_FORMAT}): update services/classifier/compiled.py")
SEQ_AT = struct.calcsize("<2sBBBxH")
STAMP_AT = struct.calcsize("<2sBBBxHq")
LID_AT = struct.calcsize("<2sBBBxHqd")
FRAME_AT = struct.calcsize("<2sBBBxHqdQ")
HEADER_SIZE = codec.HEADER.size

#: frame_step's outcomes (negative: the kernel's own error status, see tracking_kernels.step)
FAST, DECODE, FOLLOW, GENERAL = 0, 1, 2, 3

_MAX_POSITION = float(limits.MAX_ABS_POSITION)
_MAX_TIME = float(limits.MAX_TIME_S)
_MAX_SEQ = int(limits.MAX_SEQ)


@numba.njit(cache=True, inline="always")
def _u64(buf, at):
    v = np.uint64(0)
    for i in range(8):
        v |= np.uint64(buf[at + i]) << np.uint64(8 * i)
    return v


# columns of the offset table (R + 1 rows: where each filter's part starts; the last row, where the
# last one ends): parts of one kind are contiguous, filter after filter, so part r is [offs[r]:offs[r + 1]]
(O_FPAR, O_FDAT, O_IPAR, O_LAY, O_COLS, O_WHERE, O_SF, O_OUT, O_SI, O_X, O_COUNT) = range(11)


@numba.njit(cache=True, error_model="numpy")
def frame_step(buf, hdr, off, n, index, last_seq, last_stamp, previous,
               fstatic, istatic, offs, fstate, istate, q, x, decision, head, mixing,
               message, start, counter, frame_no, sizes, estimates, write):
    """One frame's bytes ``buf`` → (outcome, seq, stamp, end); see the module docstring.

    ``hdr`` (uint8, the stream's last header: its length is the frame's size, its first ``off``
    bytes are compared except seq, stamp and frame number), ``n`` joints, ``index`` (j,) columns
    of the consumer's DOFs in the frame; ``last_seq`` (−1: none), ``last_stamp`` the stream's last
    frame; ``previous`` (K,) bool each primitive's last decision. The filters: ``fstatic`` (each
    one's fpar, fdat), ``istatic`` (ipar, lay, its columns among the j, its primitives' places
    among the K), ``fstate`` (each stream state's sf, out), ``istate`` (si), sliced by ``offs``
    (R + 1, O_COUNT). ``q`` (j,) receives the frame, ``x`` each filter's columns of it, and the
    merged results: ``decision`` (K,), ``head`` (4, K) probability (at most 1), log-likelihood
    ratio, phase, duration, ``mixing`` (K, S) (NaN past a filter's own S). With ``write`` and
    outcome FAST, the frame's RecognitionBatch body (:func:`shared.batch_json.write_body`: message
    ``counter``, the stream's frame ``frame_no``, each primitive's ``sizes`` mixing values, the
    ``estimates`` bits) is at ``message[start:end]`` after the head the caller put there; else
    ``end`` is 0.
    """
    bits = np.empty(1, np.uint64)
    value = bits.view(np.float64)
    size = hdr.shape[0]
    if len(buf) != size:
        return DECODE, 0, 0.0, 0
    for i in range(SEQ_AT):
        if buf[i] != hdr[i]:
            return DECODE, 0, 0.0, 0
    for i in range(LID_AT, FRAME_AT):
        if buf[i] != hdr[i]:
            return DECODE, 0, 0.0, 0
    for i in range(HEADER_SIZE, off):
        if buf[i] != hdr[i]:
            return DECODE, 0, 0.0, 0
    seq = np.int64(_u64(buf, SEQ_AT))
    bits[0] = _u64(buf, STAMP_AT)
    stamp = value[0]
    if not (0.0 <= stamp <= _MAX_TIME and 0 <= seq <= _MAX_SEQ):  # a NaN fails too
        return DECODE, 0, 0.0, 0
    for j in range(n):
        bits[0] = _u64(buf, off + 8 * j)
        if not (-_MAX_POSITION <= value[0] <= _MAX_POSITION):
            return DECODE, 0, 0.0, 0
    if size > off + 8 * n:  # velocities: finite (decode_single's test)
        total = 0.0
        for j in range(n):
            bits[0] = _u64(buf, off + 8 * (n + j))
            total += value[0]
        if not np.isfinite(total):
            return DECODE, 0, 0.0, 0
    for c in range(index.shape[0]):
        bits[0] = _u64(buf, off + 8 * index[c])
        q[c] = value[0]
    if last_seq < 0 or seq != last_seq + 1 or stamp < last_stamp:
        return FOLLOW, seq, stamp, 0
    common = True
    for r in range(offs.shape[0] - 1):
        cols = istatic[offs[r, O_COLS]:offs[r + 1, O_COLS]]
        xr = x[offs[r, O_X]:offs[r + 1, O_X]]
        for c in range(cols.shape[0]):
            xr[c] = q[cols[c]]
        out = fstate[offs[r, O_OUT]:offs[r + 1, O_OUT]]
        status = K.step(fstatic[offs[r, O_FPAR]:offs[r + 1, O_FPAR]], istatic[offs[r, O_IPAR]:offs[r + 1, O_IPAR]],
                        fstatic[offs[r, O_FDAT]:offs[r + 1, O_FDAT]], fstate[offs[r, O_SF]:offs[r + 1, O_SF]],
                        istate[offs[r, O_SI]:offs[r + 1, O_SI]], istatic[offs[r, O_LAY]:offs[r + 1, O_LAY]],
                        xr, stamp, out)
        if status != 0:  # the same time and checked values for every filter: the first refuses, or none
            return status, seq, stamp, 0
        where = istatic[offs[r, O_WHERE]:offs[r + 1, O_WHERE]]
        k = where.shape[0]
        width = out.shape[0] // k
        for p in range(k):
            row, to = p * width, where[p]
            probability, llr, phase = out[row + K.O_PROB], out[row + K.O_LLR], out[row + K.O_PHASE]
            decision[to] = out[row + K.O_DECISION] > 0.5
            if decision[to] != previous[to] or not (np.isfinite(probability) and np.isfinite(llr)
                                                    and np.isfinite(phase)):
                common = False
            head[0, to] = min(probability, 1.0)  # rounding never leaves [0, 1] in a message
            head[1, to] = llr
            head[2, to] = phase
            head[3, to] = out[row + K.O_DURATION]
            for m in range(mixing.shape[1]):
                mixing[to, m] = out[row + K.OUT_FIXED + m] if m < width - K.OUT_FIXED else np.nan
    if not common:
        return GENERAL, seq, stamp, 0
    end = 0
    if write:
        seqs = np.empty(1, np.int64)
        stamps = np.empty(1)
        frames = np.empty(1, np.int64)
        seqs[0], stamps[0], frames[0] = seq, stamp, frame_no
        kk = decision.shape[0]
        end = write_body(message, start, counter, seqs, stamps, frames, head[0:1], head[1:2], decision.reshape((1, kk)),
                         head[2:3], mixing.reshape((1, kk, mixing.shape[1])), sizes, head[3:4], estimates)
        if end < 0:  # cannot be after the checks above; the general path words it
            return GENERAL, seq, stamp, 0
    return FAST, seq, stamp, end


class CompiledVocabulary:
    """A vocabulary's tracking filters concatenated for :func:`frame_step` (made once per vocabulary)."""

    def __init__(self, vocabulary, parts: list[tuple]) -> None:
        self.vocabulary = vocabulary
        self.primitives = len(vocabulary.primitives)
        self.dofs = len(vocabulary.dof_names)
        self.adverbs = max(int(f.ipar[K.I_SMAX]) for f, _, _ in parts)
        filters = [f for f, _, _ in parts]
        kinds = {  # per kind of part, each filter's array (of a stream's state: only its size)
            O_FPAR: [f.fpar for f in filters], O_FDAT: [f.fdat for f in filters],
            O_IPAR: [f.ipar for f in filters], O_LAY: [f.lay for f in filters],
            O_COLS: [cols for _, cols, _ in parts], O_WHERE: [where for _, _, where in parts],
            O_SF: [int(f.layout["size"]) for f in filters],
            O_OUT: [len(f.primitives) * (K.OUT_FIXED + int(f.ipar[K.I_SMAX])) for f in filters],
            O_SI: [1] * len(filters), O_X: [cols.size for _, cols, _ in parts]}
        buffers = ((O_FPAR, O_FDAT), (O_IPAR, O_LAY, O_COLS, O_WHERE), (O_SF, O_OUT), (O_SI,), (O_X,))
        self.offs = np.zeros((len(parts) + 1, O_COUNT), dtype=np.int64)
        for columns in buffers:
            at = 0
            for c in columns:
                for r, part in enumerate(kinds[c]):
                    self.offs[r, c] = at
                    at += part if isinstance(part, int) else part.size
                self.offs[len(parts), c] = at  # the kind's end: the last filter's part is [offs[R-1]:offs[R]]
        self.fstatic = np.concatenate([*kinds[O_FPAR], *kinds[O_FDAT]]).astype(np.float64)
        self.istatic = np.concatenate([np.asarray(a, dtype=np.int64) for c in (O_IPAR, O_LAY, O_COLS, O_WHERE)
                                       for a in kinds[c]])
        self.sf_sizes = kinds[O_SF]
        self.state_floats = int(self.offs[-1, O_OUT])
        self.state_ints = int(self.offs[-1, O_SI])
        self.x_size = int(self.offs[-1, O_X])

    @classmethod
    def of(cls, vocabulary) -> CompiledVocabulary | None:
        """The compiled form of ``vocabulary``, or None when it has no compiled one-frame path."""
        parts = vocabulary.one_step_filters()
        return None if parts is None else cls(vocabulary, parts)

    def stream(self, state: list, cache: HeaderCache, mapper: LayoutMapper, batch: BatchEncoder) -> CompiledStream:
        """A stream's arguments to frame_step; the recognizers' ``state`` (the vocabulary's
        new_stream(), one TrackingStream each) moves into its buffers."""
        return CompiledStream(self, state, cache, mapper, batch)


class CompiledStream:
    """One stream's arguments to :func:`frame_step`, kept in step with its :class:`HeaderCache`."""

    __slots__ = ("vocab", "fstate", "istate", "q", "x", "decision", "head", "mixing", "combined", "batch", "sizes",
                 "cache", "mapper", "plan", "hdr", "off", "n", "index", "_offsets")

    def __init__(self, vocab: CompiledVocabulary, state: list, cache: HeaderCache, mapper: LayoutMapper,
                 batch: BatchEncoder) -> None:
        self.vocab = vocab
        offs = vocab.offs
        self.fstate = np.zeros(vocab.state_floats)
        self.istate = np.zeros(vocab.state_ints, dtype=np.int64)
        for r, stream in enumerate(state):  # the Python path and frame_step step the same arrays from now on
            stream.adopt([self.fstate[offs[r, O_SF]:offs[r + 1, O_SF]]], [self.istate[offs[r, O_SI]:offs[r + 1, O_SI]]],
                         [self.fstate[offs[r, O_OUT]:offs[r + 1, O_OUT]]])
        k = vocab.primitives
        self.q = np.zeros(vocab.dofs)
        self.x = np.zeros(vocab.x_size)
        self.decision = np.zeros(k, dtype=bool)
        self.head = np.zeros((4, k))
        self.mixing = np.full((k, vocab.adverbs), np.nan)
        #: the frame's results as the general path takes them (GENERAL): views frame_step writes
        self.combined = Combined(self.head[0:1], self.head[1:2], self.decision[None], self.head[2:3],
                                 self.mixing[None], self.head[3:4])
        self.batch = batch
        self.sizes = batch.sizes(self.mixing[None])
        batch.room(1, int(self.sizes.max()))
        self.cache, self.mapper = cache, mapper
        self.plan: LayoutPlan | None = None
        self.hdr = np.zeros(0, dtype=np.uint8)
        self.off = self.n = 0
        self.index = np.zeros(0, dtype=np.int64)
        self._offsets: tuple | None = None

    def ready(self) -> bool:
        """Whether the stream's header is known and maps onto the consumer's columns (refreshed
        from the HeaderCache the usual path fills; the mapper's plan is asked each time, so an
        evicted or changed layout is noticed exactly as decode_single would)."""
        cache = self.cache
        if cache.offsets is not self._offsets:
            self._offsets = cache.offsets
            self.plan = None
            if cache.size < 0:
                return False
            lid, _flags, n, off, _need = cache.offsets
            hdr = np.zeros(cache.size, dtype=np.uint8)
            hdr[0:SEQ_AT] = np.frombuffer(cache.fixed, np.uint8)
            hdr[LID_AT:FRAME_AT] = np.frombuffer(cache.lid_bytes, np.uint8)
            hdr[HEADER_SIZE:off] = np.frombuffer(cache.names, np.uint8)
            self.hdr, self.off, self.n = hdr, off, n
            self.plan = self.mapper.plan(lid)
            if self.plan.index is not None:
                self.index = np.ascontiguousarray(self.plan.index, dtype=np.int64)
        if self.plan is None or self.plan.index is None:
            return False
        return self.mapper.plan(self._offsets[0]) is self.plan

    def step(self, payload: bytes, last_seq: int | None, last_stamp: float, previous: np.ndarray, frame_no: int,
             write: bool) -> tuple[int, int, float, int]:
        """:func:`frame_step` of this stream's frame ``payload``; with ``write`` and outcome FAST, its
        message is ``self.batch.buffer[:end]`` (numbered ``self.batch.counter + 1``)."""
        v, b = self.vocab, self.batch
        return frame_step(payload, self.hdr, self.off, self.n, self.index, -1 if last_seq is None else last_seq,
                          last_stamp, previous, v.fstatic, v.istatic, v.offs, self.fstate, self.istate, self.q, self.x,
                          self.decision, self.head, self.mixing, b.buffer, b.start, b.counter + 1, frame_no,
                          self.sizes, MIXING | DURATION, write)


def warm(vocabulary, frame_path: bool = True) -> bool:
    """Run the batch writer and (with ``frame_path``) the compiled one-frame path once on a made-up
    stream, so numba compiles them (first run on a machine) or loads them from its cache before
    the first real frame, not during it. False when the one-frame path did not run: not asked for,
    or ``vocabulary`` (a :class:`~services.classifier.vocabulary.Vocabulary`) has none."""
    k = len(vocabulary.primitives)
    adverbs = vocabulary.adverbs if vocabulary.estimates else None
    rows = np.zeros((2, k))
    writer = BatchEncoder("warm", "warm", "warm", vocabulary.model, vocabulary.primitives, adverbs)
    writer.encode(np.arange(2), rows[:, 0], np.arange(2), rows, rows, rows > 0, rows,
                  None if adverbs is None else np.zeros((2, k, max(adverbs))), None if adverbs is None else rows)
    state = vocabulary.new_stream()
    res = vocabulary.push(state, np.zeros(len(vocabulary.dof_names)), 0.0)  # the arrays the Python path passes
    writer.encode_common(0, 0.0, 1, res.probability, res.log_likelihood_ratio, res.decision, res.phase, res.mixing,
                         res.duration, np.zeros(k, dtype=bool))
    compiled = CompiledVocabulary.of(vocabulary) if frame_path else None
    if compiled is None:
        return False
    registry = LayoutRegistry()  # the made-up layout stays out of the process's registry
    registry.register(vocabulary.dof_names)
    mapper, cache = LayoutMapper(vocabulary.dof_names, registry), HeaderCache()
    fast = compiled.stream(vocabulary.new_stream(), cache, mapper, writer)
    zeros = np.zeros(len(vocabulary.dof_names))
    frames = [codec.encode_joint_state(codec.JointState(vocabulary.dof_names, zeros, stamp=0.01 * i, seq=i,
                                                        stream="warm"), names_inline=False) for i in range(2)]
    cache.offsets_of(frames[0])
    if not fast.ready():
        return False
    fast.step(frames[1], 0, 0.0, np.zeros(k, dtype=bool), 1, True)
    return True
