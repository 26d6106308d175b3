"""Decisions that cannot flip silently with floating-point rounding.

Authoring (``models/primitives/author.py``) and fitting (``shared.mocap.segments``) compare
computed numbers with thresholds and round numbers for their files. The same computation on
another CPU can differ in the last bits (BLAS kernels and SIMD math functions round
differently with and without AVX-512), so a number that lands within rounding of a threshold
could go one way on one machine and the other way on another, and two committed files made
from the same inputs would silently differ (issue 11: a path repair fired on one CPU only).

These helpers decide only when the number is at least ``margin`` away from the threshold (or
the rounding boundary), so any perturbation smaller than the margin gives the same answer; a
number inside the margin raises :class:`UnstableDecisionError`, naming the quantity, instead
of deciding at random. The default margin, 1e-9 in the number's own unit, is far above the
cross-CPU differences of these quantities (none for authoring, whose paths are bitwise equal on
both code paths; ~1e-15 m for the fitted punch's adverbs) and far below any step an author would
care about; a rounding to 3 decimals then raises for one value in 5e5, to 6 in 500.

Usage::

    if not at_least(gap_m, 0.0, "min clearance of jab exemplar 3"):   # gap < 0, decided robustly
        repair()
    duration = stable_round(raw_s, 3, "duration of jab exemplar 3")
"""

from __future__ import annotations

import math

import numpy as np

DECISION_MARGIN = 1e-9


class UnstableDecisionError(ValueError):
    """A number too close to a threshold (or rounding boundary) to decide the same way everywhere."""


def at_least(value: float, threshold: float, what: str, margin: float = DECISION_MARGIN) -> bool:
    """``value >= threshold``, raising if ``|value − threshold| < margin``."""
    value, threshold = float(value), float(threshold)
    if not (math.isfinite(value) and math.isfinite(threshold)):
        raise UnstableDecisionError(f"{what}: cannot compare {value!r} with {threshold!r}")
    if abs(value - threshold) < margin:
        raise UnstableDecisionError(
            f"{what} = {value!r} is within {margin:g} of the threshold {threshold!r}: the decision "
            f"could go either way with rounding; change an input so it is clearly on one side")
    return value >= threshold


def stable_round(value: float, digits: int, what: str, margin: float = DECISION_MARGIN) -> float:
    """``round(value, digits)``, raising if ``value`` is within ``margin`` of a rounding boundary."""
    value = float(value)
    if not math.isfinite(value):
        raise UnstableDecisionError(f"{what}: cannot round {value!r}")
    unit = 10.0 ** -digits
    boundary = (math.floor(value / unit) + 0.5) * unit  # the half-way point between two roundings
    if abs(value - boundary) < margin:
        raise UnstableDecisionError(
            f"{what} = {value!r} is within {margin:g} of the rounding boundary {boundary!r} "
            f"({digits} decimals): it could round either way; change an input")
    return round(value, digits)


def unique_argmin(values: np.ndarray, what: str, margin: float = DECISION_MARGIN) -> int:
    """Index of the smallest value, raising if another one is within ``margin`` of it."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.size == 0 or not np.all(np.isfinite(values)):
        raise UnstableDecisionError(f"{what}: need a non-empty finite 1-D array, got {values!r}")
    k = int(np.argmin(values))
    others = np.delete(values, k)
    if others.size and float(others.min()) - float(values[k]) < margin:
        close = np.flatnonzero(np.abs(values - values[k]) < margin)
        j = int(close[close != k][0])
        first, second = sorted((k, j))
        raise UnstableDecisionError(
            f"{what}: entries {first} and {second} ({float(values[first])!r}, {float(values[second])!r}) are "
            f"within {margin:g}: which is smallest could go either way with rounding")
    return k
