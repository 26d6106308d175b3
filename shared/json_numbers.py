"""JSON numbers written from compiled code, byte for byte as Python's ``json`` writes them.

The classifier's messages are mostly floats, and CPython's float ``repr`` (David Gay's shortest
round-trip conversion) costs about a microsecond a float: at five primitives, forty floats a
frame, that was the largest part of publishing a result (docs/classifier-service.md). Here:

* :func:`write_float` writes ``repr(x)`` of a finite float into a uint8 buffer: the digits by
  Raffaello Giulietti's Schubfach algorithm ("The Schubfach way to render doubles", 2020; the
  algorithm of Java's ``Double.toString`` since JDK 19), which gives the shortest decimal that
  reads back as ``x`` and, of those, the closest (ties to an even digit), as Gay's mode 0 does;
  the layout by CPython's ``format_float_short`` (``repr``): an exponent when the decimal point
  falls beyond 16 digits or 4 places after the point (``1e+16``, ``1e-05``), else positional
  with at least one digit after the point (``100.0``);
* :func:`write_int` writes an int64 in decimal.

Both are property-tested against ``repr`` and ``str`` (tests/shared/test_json_numbers.py).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numba
import numpy as np

_JIT = dict(cache=True, inline="always")
K_MIN, K_MAX = -324, 292  # the decimal exponents k of 10^-k Schubfach needs for doubles
_C_MIN = 1 << 52
_Q_MIN = -1074
_C_TINY = 3
_MASK_63 = (1 << 63) - 1


def _flog2pow10(e: int) -> int:
    return (e * 913_124_641_741) >> 38


def _g_table() -> np.ndarray:
    """(K_MAX − K_MIN + 1, 2) uint64: g1, g0 with g = g1·2^63 + g0 = ⌊10^-k / 2^r⌋ + 1 and
    2^125 ≤ 10^-k / 2^r < 2^126 (Schubfach, section 9.8.3), computed exactly."""
    rows = []
    for k in range(K_MIN, K_MAX + 1):
        r = _flog2pow10(-k) - 125
        beta = Fraction(10) ** -k / Fraction(2) ** r
        assert 2**125 <= beta < 2**126, k
        g = math.floor(beta) + 1
        rows.append((g >> 63, g & _MASK_63))
    return np.array(rows, dtype=np.uint64)


_G = _g_table()
_POW10 = np.array([10**i for i in range(19)], dtype=np.int64)


@numba.njit(**_JIT)
def _mul_high(a, b):
    """⌊a·b / 2^64⌋ of two uint64."""
    mask = np.uint64(0xFFFFFFFF)
    s32 = np.uint64(32)
    a_lo, a_hi = a & mask, a >> s32
    b_lo, b_hi = b & mask, b >> s32
    lo_lo = a_lo * b_lo
    hi_lo = a_hi * b_lo
    lo_hi = a_lo * b_hi
    hi_hi = a_hi * b_hi
    cross = (lo_lo >> s32) + (hi_lo & mask) + lo_hi
    return hi_hi + (hi_lo >> s32) + (cross >> s32)


@numba.njit(**_JIT)
def _rop(g1, g0, cp):
    """Round to odd of g·cp / 2^127 (Schubfach's rop)."""
    x1 = _mul_high(g0, cp)
    y0 = g1 * cp
    y1 = _mul_high(g1, cp)
    z = (y0 >> np.uint64(1)) + x1
    vbp = y1 + (z >> np.uint64(63))
    sticky = ((z & np.uint64(_MASK_63)) + np.uint64(_MASK_63)) >> np.uint64(63)
    return vbp | sticky


@numba.njit(**_JIT)
def _schubfach(q, c, dk, g):
    """(f, e): the shortest, closest decimal f·10^e of the double c·2^q (c ≥ _C_TINY; dk is
    Schubfach's −1 for a tiny subnormal scaled by 10, which repr does not want: always 0 here)."""
    out = np.int64(c & 1)
    cb = np.int64(c) << 2
    cbr = cb + 2
    if c != _C_MIN or q == _Q_MIN:
        cbl = cb - 2
        k = (q * 661_971_961_083) >> 41
    else:
        cbl = cb - 1
        k = (q * 661_971_961_083 - 274_743_187_321) >> 41
    h = q + ((-k * 913_124_641_741) >> 38) + 2
    g1, g0 = g[k - K_MIN, 0], g[k - K_MIN, 1]
    vb = np.int64(_rop(g1, g0, np.uint64(cb << h)))
    vbl = np.int64(_rop(g1, g0, np.uint64(cbl << h)))
    vbr = np.int64(_rop(g1, g0, np.uint64(cbr << h)))
    s = vb >> 2
    # Schubfach tries one digit fewer from s ≥ 100 (Java wants two digits at least); repr wants the
    # fewest, so from 10: only subnormals with c < 21 have s < 100 (normal doubles have s ~ 10^16)
    if s >= 10:
        sp10 = 10 * (s // 10)
        tp10 = sp10 + 10
        upin = vbl + out <= sp10 << 2
        wpin = (tp10 << 2) + out <= vbr
        if upin != wpin:
            return (sp10 if upin else tp10), k
    t = s + 1
    uin = vbl + out <= s << 2
    win = (t << 2) + out <= vbr
    if uin != win:
        return (s if uin else t), k + dk
    cmp = vb - ((s + t) << 1)
    return (s if (cmp < 0 or (cmp == 0 and (s & 1) == 0)) else t), k + dk


@numba.njit(**_JIT)
def _digits(buf, at, f, n):
    """The n decimal digits of f at buf[at:at + n]."""
    for i in range(n - 1, -1, -1):
        buf[at + i] = 48 + f % 10
        f //= 10


@numba.njit(cache=True)
def write_float(buf, at, x):
    """``repr(x)`` of a finite float at ``buf[at:]`` (uint8, room for 24 bytes); returns the new end.
    A NaN or an infinity writes nothing and returns −1 (JSON has no such numbers)."""
    if not math.isfinite(x):
        return -1
    bits = np.empty(1, np.float64)
    bits[0] = x
    raw = bits.view(np.uint64)[0]
    if raw >> np.uint64(63):
        buf[at] = 45  # '-'
        at += 1
    t = np.int64(raw & np.uint64((1 << 52) - 1))
    bq = np.int64((raw >> np.uint64(52)) & np.uint64(0x7FF))
    if bq == 0 and t == 0:
        buf[at], buf[at + 1], buf[at + 2] = 48, 46, 48  # 0.0
        return at + 3
    if bq != 0:
        mq = -_Q_MIN + 1 - bq
        c = _C_MIN | t
        if 0 < mq < 53 and ((c >> mq) << mq) == c:  # an integer below 2^53: its own digits
            f, e = c >> mq, 0
        else:
            f, e = _schubfach(-mq, c, 0, _G)
    elif t < _C_TINY:  # the two smallest subnormals: Schubfach's tiny case would give two digits (Java's
        f, e = (5, -324) if t == 1 else (1, -323)  # 4.9E-324), repr the shortest: 5e-324, 1e-323
    else:
        f, e = _schubfach(_Q_MIN, t, 0, _G)
    while f % 10 == 0:  # trailing zeros belong to the exponent
        f //= 10
        e += 1
    n = 1
    while n < 19 and f >= _POW10[n]:
        n += 1
    point = n + e  # the value is 0.d1…dn × 10^point
    if point < -3 or point > 16:
        buf[at] = 48 + f // _POW10[n - 1]
        at += 1
        if n > 1:
            buf[at] = 46  # '.'
            _digits(buf, at + 1, f % _POW10[n - 1], n - 1)
            at += n
        exp = point - 1
        buf[at] = 101  # 'e'
        buf[at + 1] = 43 if exp >= 0 else 45
        exp = abs(exp)
        width = 2 if exp < 100 else 3
        _digits(buf, at + 2, exp, width)
        return at + 2 + width
    if point <= 0:
        buf[at], buf[at + 1] = 48, 46  # 0.
        at += 2
        for _ in range(-point):
            buf[at] = 48
            at += 1
        _digits(buf, at, f, n)
        return at + n
    if point < n:
        _digits(buf, at, f // _POW10[n - point], point)
        buf[at + point] = 46
        _digits(buf, at + point + 1, f % _POW10[n - point], n - point)
        return at + n + 1
    _digits(buf, at, f, n)
    at += n
    for _ in range(point - n):
        buf[at] = 48
        at += 1
    buf[at], buf[at + 1] = 46, 48  # .0
    return at + 2


@numba.njit(cache=True)
def write_int(buf, at, v):
    """``str(v)`` of an int64 at ``buf[at:]`` (room for 20 bytes); returns the new end."""
    if v < 0:
        buf[at] = 45
        at += 1
        if v == -9223372036854775808:  # |v| is not an int64: 9223372036854775807, and 7 → 8
            _digits(buf, at, -(v + 1), 19)
            buf[at + 18] += 1
            return at + 19
        v = -v
    n = 1
    while n < 19 and v >= _POW10[n]:
        n += 1
    _digits(buf, at, v, n)
    return at + n
