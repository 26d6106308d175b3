"""Decisions and roundings that raise instead of flipping with rounding (shared.decisions)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.decisions import DECISION_MARGIN, UnstableDecisionError, at_least, stable_round, unique_argmin


def test_at_least_decides_only_outside_the_margin():
    assert at_least(1e-6, 0.0, "gap") and not at_least(-1e-6, 0.0, "gap")
    assert at_least(0.85, 0.15, "s") and not at_least(0.15, 0.85, "s")
    for value in (0.0, 0.5e-9, -0.5e-9, 0.999e-9):
        with pytest.raises(UnstableDecisionError, match=r"^deepest gap = .* is within 1e-09 of the threshold 0.0"):
            at_least(value, 0.0, "deepest gap")
    # robust: any perturbation below the margin gives the same answer as far as it decides at all
    rng = np.random.default_rng(3)
    for value in rng.uniform(-1e-6, 1e-6, 200):
        if abs(value) >= 2 * DECISION_MARGIN:
            assert at_least(value + rng.uniform(-1, 1) * 1e-9, 0.0, "x") == (value >= 0)
    with pytest.raises(UnstableDecisionError, match="cannot compare nan"):
        at_least(float("nan"), 0.0, "x")


def test_stable_round_raises_on_a_rounding_boundary():
    assert stable_round(0.40949, 3, "d") == 0.409 and stable_round(0.40951, 3, "d") == 0.41
    assert stable_round(-0.2666666, 6, "d") == -0.266667
    with pytest.raises(UnstableDecisionError, match=r"^duration = 0.4095 is within 1e-09 of the rounding boundary"):
        stable_round(0.4095, 3, "duration")
    with pytest.raises(UnstableDecisionError, match="rounding boundary"):
        stable_round(0.4095 + 3e-10, 3, "duration")
    with pytest.raises(UnstableDecisionError, match="cannot round inf"):
        stable_round(float("inf"), 3, "d")


def test_unique_argmin_raises_on_a_near_tie():
    assert unique_argmin(np.array([0.3, -0.2, 0.1]), "gaps") == 1
    with pytest.raises(UnstableDecisionError, match=r"^gaps: entries 1 and 2 \(-0.2, -0.2000000001\)"):
        unique_argmin(np.array([0.3, -0.2, -0.2000000001]), "gaps")
    with pytest.raises(UnstableDecisionError, match="non-empty finite"):
        unique_argmin(np.array([]), "gaps")
