"""Benchmark of the primitive core: RBF fidelity and fit time, interpolation time on the real call path.

Keys of the JSON object (the last line printed):

* ``benchmark``: "core".
* ``rbf_k``: RBFs per DOF (25).
* ``rbf_mse_max_rad2``: the worst per-DOF mean squared error (rad²) of fitting and re-evaluating
  ``trajectories`` smooth 12-DOF joint trajectories (min-jerk moves within ±2 rad plus a wobble) of
  100, 200, 300 and 500 samples; ``rbf_max_abs_err_rad``: the worst single-sample error (rad).
* ``rbf_fit_us``: median µs of one ``rbf.fit_coefficients`` call, 200 samples × 12 DOF.
* ``interp_us_median``: median µs of one ``Primitive.variation(adverbs)`` call — the controller's
  call (``shared.control.primitive_module``): the Verbs-and-Adverbs blend of the 9 exemplars'
  12 × 25 coefficients and duration of the committed ``models/primitives/jab.json``, plus the
  reshape into (dofs, k) and the duration, a fresh in-range adverb point each call.
* ``interp_kernel_us_median``: the same blend through ``AdverbInterpolator.__call__`` into a
  preallocated buffer (the compiled kernel and its dispatch only, no allocation or reshape).
* ``interp_exemplars``, ``interp_dofs``, ``interp_adverbs``: the blended primitive's sizes.
* ``calls``: timed calls per repeat; every time is the median over ``repeats`` repeats.
* ``load_average_1min``: the machine's load average before and after (it is shared).
* ``targets``, ``targets_met``: rbf_mse_max_rad2 ≤ 1e-6 and interp_us_median ≤ 2 µs.
* ``quick``: true for a ``--quick`` run (fewer trajectories and calls: a smoke test, not a figure).

Run: ``.venv/bin/python benchmarks/core.py [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from shared import rbf  # noqa: E402
from shared.primitive import PRIMITIVES_DIR, Primitive  # noqa: E402

RNG = np.random.default_rng(20260101)
TARGETS = {"rbf_mse_max_rad2": 1e-6, "interp_us_median": 2.0}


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


def median_per_call(fn, args: list, repeats: int) -> float:
    """Median over repeats of the mean seconds per ``fn(a)`` over every a in args."""
    for a in args[:64]:
        fn(a)  # warm-up / compile
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a in args:
            fn(a)
        samples.append((time.perf_counter() - t0) / len(args))
    return float(np.median(samples))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a few trajectories and calls (smoke test)")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    k = rbf.DEFAULT_RBF_COUNT
    per_length, calls, repeats = (2, 500, 3) if args.quick else (25, 20_000, 9)

    worst_mse, worst_abs = 0.0, 0.0
    for n_samples in (100, 200, 300, 500):
        for _ in range(per_length):
            y = smooth_trajectories(n_samples)
            t = np.linspace(0, 1, n_samples)
            err = rbf.evaluate(rbf.fit_coefficients(t, y, k), t) - y
            worst_mse = max(worst_mse, float((err**2).mean(axis=0).max()))
            worst_abs = max(worst_abs, float(np.abs(err).max()))

    t200, y200 = np.linspace(0, 1, 200), smooth_trajectories(200)
    fit_s = median_time(lambda: rbf.fit_coefficients(t200, y200, k), repeats=3 if args.quick else 7,
                        inner=5 if args.quick else 50)

    jab = Primitive.load(PRIMITIVES_DIR / "jab.json")
    hull = jab.exemplar_adverbs
    # A fresh adverb point for every call, prepared beforehand so the timed loop is just the calls.
    queries = [RNG.dirichlet(np.ones(len(hull))) @ hull for _ in range(calls)]  # inside the exemplar hull
    variation_s = median_per_call(jab.variation, queries, repeats)
    interp, out = jab.interpolator, np.empty(jab.interpolator(queries[0]).shape)
    kernel_s = median_per_call(lambda q: interp(q, out), queries, repeats)

    return {
        "benchmark": "core",
        "rbf_k": k,
        "trajectories": 4 * per_length,
        "rbf_mse_max_rad2": worst_mse,
        "rbf_max_abs_err_rad": worst_abs,
        "rbf_fit_us": round(fit_s * 1e6, 2),
        "interp_exemplars": len(jab.exemplars),
        "interp_dofs": len(jab.dofs),
        "interp_adverbs": len(jab.adverbs),
        "interp_us_median": round(variation_s * 1e6, 3),
        "interp_kernel_us_median": round(kernel_s * 1e6, 3),
        "calls": calls,
        "repeats": repeats,
        "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        "targets": TARGETS,
        "targets_met": {"rbf_mse_max_rad2": worst_mse <= TARGETS["rbf_mse_max_rad2"],
                        "interp_us_median": variation_s * 1e6 <= TARGETS["interp_us_median"]},
        "quick": args.quick,
    }


if __name__ == "__main__":
    print(json.dumps(main()))
