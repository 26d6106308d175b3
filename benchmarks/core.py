"""Benchmark of the primitive core: RBF fidelity and fit time, interpolation time.

Run: ``.venv/bin/python benchmarks/core.py``  (last line: one JSON object)
Targets: rbf_mse_max_rad2 ≤ 1e-6, interp_us_median ≤ 2.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared import rbf  # noqa: E402
from shared.interpolation import AdverbInterpolator  # noqa: E402

RNG = np.random.default_rng(20260101)


def smooth_trajectories(n_samples: int, dofs: int = 12) -> np.ndarray:
    """Min-jerk moves between random angles in ±2 rad plus a gentle wobble: joint-like curves."""
    t = np.linspace(0.0, 1.0, n_samples)[:, None]
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    start, end = RNG.uniform(-1.8, 1.8, (2, dofs))
    wobble = RNG.uniform(-0.2, 0.2, dofs) * np.sin(np.pi * t * RNG.integers(1, 3, dofs))
    return start + (end - start) * s + wobble  # stays within ±2 rad


def median_time(fn, repeats: int, inner: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return float(np.median(samples))


def main() -> dict:
    k = rbf.DEFAULT_RBF_COUNT
    worst_mse, worst_abs = 0.0, 0.0
    for n_samples in (100, 200, 300, 500):
        for _ in range(25):
            y = smooth_trajectories(n_samples)
            t = np.linspace(0, 1, n_samples)
            err = rbf.evaluate(rbf.fit_coefficients(t, y, k), t) - y
            worst_mse = max(worst_mse, float((err**2).mean(axis=0).max()))
            worst_abs = max(worst_abs, float(np.abs(err).max()))

    t200, y200 = np.linspace(0, 1, 200), smooth_trajectories(200)
    fit_s = median_time(lambda: rbf.fit_coefficients(t200, y200, k), repeats=7, inner=50)

    grid = np.array([[x, y, z] for x in (0.4,) for y in (-0.2, 0.0, 0.2) for z in (1.2, 1.4, 1.6)])
    grid[:, 0] += RNG.uniform(0.0, 0.05, 9)  # reach varies a little with the target, as in the primitives
    coeffs = RNG.normal(0, 1, (9, 12 * k))
    interp = AdverbInterpolator(grid, coeffs)
    out = np.empty(12 * k)
    # A fresh adverb point for every call, prepared beforehand so the timed loop is just the calls.
    queries = [RNG.dirichlet(np.ones(9)) @ grid for _ in range(20000)]  # points inside the exemplar hull
    for q in queries[:64]:
        interp(q, out)  # warm-up / compile
    samples = []
    for _ in range(9):
        t0 = time.perf_counter()
        for q in queries:
            interp(q, out)
        samples.append((time.perf_counter() - t0) / len(queries))
    interp_s = float(np.median(samples))
    return {
        "rbf_k": k,
        "rbf_mse_max_rad2": worst_mse,
        "rbf_max_abs_err_rad": worst_abs,
        "rbf_fit_us": fit_s * 1e6,
        "interp_exemplars": 9,
        "interp_dofs": 12,
        "interp_adverbs": 3,
        "interp_us_median": interp_s * 1e6,
        "targets": {"rbf_mse_max_rad2": 1e-6, "interp_us_median": 2.0},
        "meets_targets": worst_mse <= 1e-6 and interp_s * 1e6 <= 2.0,
    }


if __name__ == "__main__":
    print(json.dumps(main()))
