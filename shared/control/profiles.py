"""Bell-shaped timing: the minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ and its rate.

Usage::

    s = min_jerk(np.linspace(0, 1, 50))   # 0 → 1 with zero velocity and acceleration at both ends
"""

from __future__ import annotations

import numpy as np


def min_jerk(tau: np.ndarray | float) -> np.ndarray | float:
    """Position of the minimum-jerk profile at normalized time τ (clipped to [0, 1])."""
    t = np.clip(tau, 0.0, 1.0)
    # products, not t**3: numpy's power ufunc has an AVX-512 variant that rounds differently, and
    # authored paths (models/primitives/author.py) must come out the same on every CPU
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def min_jerk_rate(tau: np.ndarray | float) -> np.ndarray | float:
    """ds/dτ of :func:`min_jerk`: 30 τ² (1 − τ)², a bell peaking at 1.875 for τ = 0.5."""
    t = np.clip(tau, 0.0, 1.0)
    return 30.0 * t**2 * (1.0 - t) ** 2
