"""Bitset time sets for the recognizer: B time bins packed into W = B/64 uint64 words.

A set lives in a row of a 3-D uint64 array, ``s[k, r, :]`` (bin b is bit ``b % 64`` of word
``b // 64``); helpers take the array and the two indices rather than a 1-D view, because numba
reference-counts every view it creates (an atomic increment and decrement per view), which
measured as a large share of the per-frame cost. "No bin" is spelled ``nb`` (= B).

Usage (inside numba code)::

    b = first_bit(s, k, r, nb)        # smallest bin in s[k, r], or nb if empty
    c = popcount_set(s, k, r)         # number of bins in s[k, r]
"""

from __future__ import annotations

import numba
import numpy as np
from numba.core import types
from numba.core.extending import intrinsic
from numba.cpython.unsafe.numbers import trailing_zeros

ONES = np.uint64(0xFFFFFFFFFFFFFFFF)
ZERO = np.uint64(0)
U1 = np.uint64(1)
_JIT = dict(cache=True, inline="always", error_model="numpy")


@intrinsic
def _ctpop(typingctx, src):
    """LLVM's population count of an integer (one instruction with popcnt)."""
    if not isinstance(src, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])

    return src(src), codegen


@numba.njit(**_JIT)
def popcount(x: np.uint64) -> int:
    return int(_ctpop(x))


@numba.njit(**_JIT)
def ctz(x: np.uint64) -> int:
    return int(trailing_zeros(x))


@numba.njit(**_JIT)
def popcount_set(s, k, r) -> int:
    c = 0
    for w in range(s.shape[2]):
        c += int(_ctpop(s[k, r, w]))
    return c


@numba.njit(**_JIT)
def is_empty(s, k, r) -> bool:
    for w in range(s.shape[2]):
        if s[k, r, w] != ZERO:
            return False
    return True


@numba.njit(**_JIT)
def first_bit(s, k, r, nb) -> int:
    """Smallest set bin of s[k, r], or nb."""
    for w in range(s.shape[2]):
        x = s[k, r, w]
        if x != ZERO:
            return (w << 6) + int(trailing_zeros(x))
    return nb


@numba.njit(**_JIT)
def kth_bit(s, k, r, idx, nb) -> int:
    """The idx-th (0-based) set bin of s[k, r], or nb if it has at most idx bins."""
    for w in range(s.shape[2]):
        x = s[k, r, w]
        c = int(_ctpop(x))
        if idx < c:
            for _ in range(idx):
                x &= x - U1  # drop the lowest set bit
            return (w << 6) + int(trailing_zeros(x))
        idx -= c
    return nb


@numba.njit(**_JIT)
def median_bit(s, k, r, nb) -> int:
    """The lower median of the set bins of s[k, r], or nb if empty."""
    c = popcount_set(s, k, r)
    if c == 0:
        return nb
    return kth_bit(s, k, r, (c - 1) // 2, nb)


@numba.njit(**_JIT)
def suffix_word(w: int, q: int) -> np.uint64:
    """Word w of the set of bins >= q (the [q, 1] hypothesis)."""
    lo = w << 6
    if q <= lo:
        return ONES
    if q >= lo + 64:
        return ZERO
    return ONES << np.uint64(q - lo)
