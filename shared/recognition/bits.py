"""Bitset time sets for the recognizer: B time bins packed into W = B/64 uint64 words.

Every function is a small ``numba.njit`` helper meant to be inlined into the recognition
kernels; a set is a contiguous ``uint64[W]`` view (bin b is bit ``b % 64`` of word ``b // 64``).
The empty set and "no bin" are spelled ``B`` where a bin index is returned.

Usage (inside numba code)::

    b = first_bit(s, nbins)        # smallest bin in s, or nbins if s is empty
    c = popcount_set(s)            # number of bins in s
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.core.extending import intrinsic
from numba.cpython.unsafe.numbers import trailing_zeros

ONES = np.uint64(0xFFFFFFFFFFFFFFFF)
ZERO = np.uint64(0)
U1 = np.uint64(1)


@intrinsic
def _ctpop(typingctx, src):
    """LLVM's population count of an integer (one instruction with popcnt)."""
    if not isinstance(src, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])

    return src(src), codegen


@numba.njit(cache=True, inline="always")
def popcount(x: np.uint64) -> int:
    return int(_ctpop(x))


@numba.njit(cache=True, inline="always")
def popcount_set(s: np.ndarray) -> int:
    c = 0
    for w in range(s.shape[0]):
        c += int(_ctpop(s[w]))
    return c


@numba.njit(cache=True, inline="always")
def is_empty(s: np.ndarray) -> bool:
    for w in range(s.shape[0]):
        if s[w] != ZERO:
            return False
    return True


@numba.njit(cache=True, inline="always")
def next_set(s: np.ndarray, b: int, nbins: int) -> int:
    """Smallest set bin >= b, or nbins."""
    if b >= nbins:
        return nbins
    w = b >> 6
    x = s[w] & (ONES << np.uint64(b & 63))
    while True:
        if x != ZERO:
            return (w << 6) + int(trailing_zeros(x))
        w += 1
        if w >= s.shape[0]:
            return nbins
        x = s[w]


@numba.njit(cache=True, inline="always")
def next_clear(s: np.ndarray, b: int, nbins: int) -> int:
    """Smallest clear bin >= b, or nbins."""
    if b >= nbins:
        return nbins
    w = b >> 6
    x = (~s[w]) & (ONES << np.uint64(b & 63))
    while True:
        if x != ZERO:
            return (w << 6) + int(trailing_zeros(x))
        w += 1
        if w >= s.shape[0]:
            return nbins
        x = ~s[w]


@numba.njit(cache=True, inline="always")
def first_bit(s: np.ndarray, nbins: int) -> int:
    return next_set(s, 0, nbins)


@numba.njit(cache=True, inline="always")
def kth_bit(s: np.ndarray, k: int, nbins: int) -> int:
    """The k-th (0-based) set bin of s, or nbins if s has at most k bins."""
    for w in range(s.shape[0]):
        x = s[w]
        c = int(_ctpop(x))
        if k < c:
            for _ in range(k):
                x &= x - U1  # drop the lowest set bit
            return (w << 6) + int(trailing_zeros(x))
        k -= c
    return nbins


@numba.njit(cache=True, inline="always")
def median_bit(s: np.ndarray, nbins: int) -> int:
    """The lower median of the set bins of s, or nbins if empty."""
    c = popcount_set(s)
    if c == 0:
        return nbins
    return kth_bit(s, (c - 1) // 2, nbins)


@numba.njit(cache=True, inline="always")
def suffix_into(out: np.ndarray, q: int) -> None:
    """out = the bins >= q (the [q, 1] hypothesis); q >= B gives the empty set."""
    for w in range(out.shape[0]):
        lo = w << 6
        if q <= lo:
            out[w] = ONES
        elif q >= lo + 64:
            out[w] = ZERO
        else:
            out[w] = ONES << np.uint64(q - lo)
