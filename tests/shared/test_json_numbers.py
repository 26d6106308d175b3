"""Compiled JSON numbers are exactly Python's: repr of floats, str of ints (shared.json_numbers)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.json_numbers import write_float, write_int

BUF = np.zeros(64, dtype=np.uint8)


def fmt(x: float) -> str:
    end = write_float(BUF, 3, x)  # not at 0: the offset is honoured
    return BUF[3:end].tobytes().decode("ascii")


def fmt_int(v: int) -> str:
    end = write_int(BUF, 5, v)
    return BUF[5:end].tobytes().decode("ascii")


def _mismatches(values) -> list[tuple[str, str]]:
    return [(repr(x), fmt(x)) for x in values if fmt(x) != repr(x)]


@settings(max_examples=3000, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_any_float_is_written_as_repr_writes_it(x):
    assert fmt(x) == repr(x)


def test_random_bit_patterns_are_written_as_repr_writes_them():
    rng = np.random.default_rng(2026)
    bits = rng.integers(0, 2**64 - 1, 150_000, dtype=np.uint64, endpoint=True)
    values = [x for x in bits.view(np.float64).tolist() if math.isfinite(x)]
    assert len(values) > 149_000 and _mismatches(values) == []


def test_the_edges_of_the_conversion_and_of_the_layout():
    """Every power of two (each a boundary where the spacing of doubles changes), every power of
    ten in range and its neighbours, the smallest subnormals, integers around 2^53, and the
    values either side of the switches to exponent form (16 digits before the point, 4 after)."""
    values = [math.ldexp(1.0, e) for e in range(-1074, 1024)]
    for e in range(-323, 309):
        p = float(f"1e{e}")
        values += [p, math.nextafter(p, 0.0), math.nextafter(p, math.inf)]
    values += [i * 5e-324 for i in range(1, 2000)]
    values += [float(2**53 + d) for d in range(-40, 40)] + [2.0**53 * (1 + i * 2**-52) for i in range(40)]
    for edge in (1e16, 1e-4, 1e-5, 9999999999999998.0, 0.0001, 0.00009999999999999999):
        values += [edge, math.nextafter(edge, 0.0), math.nextafter(edge, math.inf)]
    values += [0.1, 0.2, 0.3, 1 / 3, 2 / 3, 0.5, 1.7976931348623157e308, 2.2250738585072014e-308,
               2.225073858507201e-308, 123456789012345678.0, 1e23, 8.41e21, 5e-324, 1e-323, 1.5e-323]
    values += [-v for v in values]
    assert _mismatches(values) == []
    assert fmt(0.0) == "0.0" and fmt(-0.0) == "-0.0"


def test_nan_and_infinities_are_not_written():
    for x in (math.nan, math.inf, -math.inf):
        BUF[:] = 7
        assert write_float(BUF, 2, x) == -1 and (BUF == 7).all()


@given(st.integers(min_value=-2**63, max_value=2**63 - 1))
def test_any_int64_is_written_as_str_writes_it(v):
    assert fmt_int(v) == str(v)


def test_the_edges_of_int64():
    for v in (0, 1, -1, 9, 10, 99, 100, 10**18 - 1, 10**18, 2**53 - 1, 2**63 - 1, -2**63, -2**63 + 1):
        assert fmt_int(v) == str(v)
