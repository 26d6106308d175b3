"""The varying part of a RecognitionBatch message, written as JSON by compiled code.

:class:`shared.streams.BatchEncoder` owns the message: a per-stream head (source, stream,
instance, model, primitives) formatted once, then this body for T frames of k primitives:
``"counter":…,"seq":[…],"stamp":[…],"frames":[…],"probability":[[…]],"log_likelihood_ratio":[[…]],
"decision":[[…]],"phase":[[…]]``, optionally ``"mixing":[[[…]|null]]`` and ``"duration_s":[[…|null]]``,
and the closing brace. The bytes are those ``json.dumps(body, separators=(",", ":"))`` gives for the
same values (tests/shared/test_batch_json.py): numbers by :mod:`shared.json_numbers`.

An estimate is written only where it exists: primitive j's mixing row (its first ``sizes[j]``
values) and its duration where all of them (and the duration, when durations are written) are
finite, ``null`` elsewhere; with durations alone, each where finite.
"""

from __future__ import annotations

import numba
import numpy as np

from shared.json_numbers import write_float, write_int

#: what the body carries besides the fixed fields (bits of ``estimates``)
MIXING, DURATION = 1, 2

#: the most bytes a float takes (-1.2345678901234567e-308), an int64, true/false, null
_FLOAT, _INT = 24, 20


def max_body_bytes(frames: int, k: int, adverbs: int) -> int:
    """An upper bound on the body's bytes for ``frames`` frames of ``k`` primitives."""
    per_primitive = 4 * (_FLOAT + 1) + 6 + (adverbs * (_FLOAT + 1) + 3)
    return 200 + frames * (3 * (_INT + _FLOAT) + 16 + k * per_primitive)


def _literal(text: str) -> np.ndarray:
    return np.frombuffer(text.encode("ascii"), dtype=np.uint8).copy()


_COUNTER = _literal('"counter":')
_SEQ = _literal(',"seq":[')
_STAMP = _literal('],"stamp":[')
_FRAMES = _literal('],"frames":[')
_PROBABILITY = _literal('],"probability":[')
_LLR = _literal('],"log_likelihood_ratio":[')
_DECISION = _literal('],"decision":[')
_PHASE = _literal('],"phase":[')
_MIXING = _literal('],"mixing":[')
_DURATION = _literal('],"duration_s":[')
_TRUE = _literal("true")
_FALSE = _literal("false")
_NULL = _literal("null")


@numba.njit(cache=True, inline="always")
def _put(buf, at, text):
    for i in range(text.shape[0]):
        buf[at + i] = text[i]
    return at + text.shape[0]


@numba.njit(cache=True, inline="always")
def _comma(buf, at, i):
    """A comma before every item but the first (``i`` the item's index)."""
    if i:
        buf[at] = 44  # ,
        return at + 1
    return at


@numba.njit(cache=True)
def _ints(buf, at, values):
    """v,v,… of (T,) ints (the brackets are the caller's)."""
    for i in range(values.shape[0]):
        at = write_int(buf, _comma(buf, at, i), values[i])
    return at


@numba.njit(cache=True)
def _items(buf, at, values):
    """v,v,… of (T,) floats (the brackets are the caller's); −1 on a non-finite value."""
    for i in range(values.shape[0]):
        at = write_float(buf, _comma(buf, at, i), values[i])
        if at < 0:
            return -1
    return at


@numba.njit(cache=True)
def _rows(buf, at, values):
    """[…],[…] of (T, k) floats; −1 on a non-finite value."""
    for t in range(values.shape[0]):
        at = _comma(buf, at, t)
        buf[at] = 91  # [
        at = _items(buf, at + 1, values[t])
        if at < 0:
            return -1
        buf[at] = 93  # ]
        at += 1
    return at


@numba.njit(cache=True)
def _decisions(buf, at, decision):
    """[true,false,…],[…] of (T, k) bools."""
    for t in range(decision.shape[0]):
        at = _comma(buf, at, t)
        buf[at] = 91
        at += 1
        for j in range(decision.shape[1]):
            at = _put(buf, _comma(buf, at, j), _TRUE if decision[t, j] else _FALSE)
        buf[at] = 93
        at += 1
    return at


@numba.njit(cache=True)
def _has_estimate(mixing, duration, sizes, estimates, t, j):
    if estimates & MIXING:
        for s in range(sizes[j]):
            if not np.isfinite(mixing[t, j, s]):
                return False
    if estimates & DURATION:
        return np.isfinite(duration[t, j])
    return True


@numba.njit(cache=True)
def _estimates(buf, at, n, k, mixing, duration, sizes, estimates, what):
    """[[…]|null,…],[…] of each of k primitives' mixing row (``what`` MIXING) or duration (DURATION)
    at each of n frames where it has an estimate, null elsewhere."""
    for t in range(n):
        at = _comma(buf, at, t)
        buf[at] = 91
        at += 1
        for j in range(k):
            at = _comma(buf, at, j)
            if not _has_estimate(mixing, duration, sizes, estimates, t, j):
                at = _put(buf, at, _NULL)
            elif what == MIXING:
                buf[at] = 91
                at = _items(buf, at + 1, mixing[t, j, :sizes[j]])  # finite: _has_estimate said so
                buf[at] = 93
                at += 1
            else:
                at = write_float(buf, at, duration[t, j])
        buf[at] = 93
        at += 1
    return at


@numba.njit(cache=True)
def write_body(buf, at, counter, seq, stamp, frames, probability, llr, decision, phase, mixing, sizes, duration,
               estimates):
    """The body (see the module docstring) at ``buf[at:]``; returns its end, or −1 when a stamp,
    probability, log-likelihood ratio or phase is not finite (then the batch is not sent).
    ``seq``, ``stamp``, ``frames`` (T,); ``probability``, ``llr``, ``decision``, ``phase``,
    ``duration`` (T, k); ``mixing`` (T, k, ≥ max(sizes)); ``estimates`` the bits MIXING, DURATION."""
    n, k = probability.shape[0], probability.shape[1]
    at = write_int(buf, _put(buf, at, _COUNTER), counter)
    at = _ints(buf, _put(buf, at, _SEQ), seq)
    at = _items(buf, _put(buf, at, _STAMP), stamp)
    if at < 0:
        return -1
    at = _ints(buf, _put(buf, at, _FRAMES), frames)
    at = _rows(buf, _put(buf, at, _PROBABILITY), probability)
    if at < 0:
        return -1
    at = _rows(buf, _put(buf, at, _LLR), llr)
    if at < 0:
        return -1
    at = _decisions(buf, _put(buf, at, _DECISION), decision)
    at = _rows(buf, _put(buf, at, _PHASE), phase)
    if at < 0:
        return -1
    if estimates & MIXING:
        at = _estimates(buf, _put(buf, at, _MIXING), n, k, mixing, duration, sizes, estimates, MIXING)
    if estimates & DURATION:
        at = _estimates(buf, _put(buf, at, _DURATION), n, k, mixing, duration, sizes, estimates, DURATION)
    buf[at] = 93
    buf[at + 1] = 125  # }
    return at + 2


@numba.njit(cache=True)
def write_common_frame(buf, at, counter, seq, stamp, frame_no, probability, llr, decision, phase, mixing, sizes,
                       duration, estimates, previous):
    """One frame's body (arrays (1, k), ``mixing`` (1, k, S)) when it is the common frame: its
    probabilities, ratios and phases finite and every decision as in ``previous`` (k,); the
    probabilities written at most 1. Returns the body's end, or 0 for any other frame (then the
    caller's general path decides what to send)."""
    k = probability.shape[1]
    clipped = np.empty((1, k))
    for j in range(k):
        if decision[0, j] != previous[j] or not (np.isfinite(probability[0, j]) and np.isfinite(llr[0, j])
                                                 and np.isfinite(phase[0, j])):
            return 0
        clipped[0, j] = min(probability[0, j], 1.0)  # rounding never leaves [0, 1] in a message
    seqs = np.empty(1, np.int64)
    stamps = np.empty(1)
    frames = np.empty(1, np.int64)
    seqs[0], stamps[0], frames[0] = seq, stamp, frame_no
    end = write_body(buf, at, counter, seqs, stamps, frames, clipped, llr, decision, phase, mixing, sizes, duration,
                     estimates)
    return max(end, 0)
