"""Measurement: what regularizing the RBF fit (``shared.rbf``, ``rcond``) buys and costs (issue 11).

The basis of eqs. 1–4 has κ ≈ 8e9, so the exact least-squares coefficients are large and their
low digits rounding noise. For each relative singular-value cutoff (``none`` = the exact fit of
eq. 6, then 1e-9 … 1e-5) this fits the same samples as the project does: ``authored``, every
exemplar path of ``models/primitives/author.py`` (101 samples each); ``punch``, the five segments
of ``models/primitives/segments/punch.json`` retargeted at 1 kHz. Not a speed benchmark, and no
target: the figures are what ``shared.rbf.DEFAULT_RCOND`` was chosen by (docs/primitives-controller.md).

Keys of the JSON object (the last line printed):

* ``benchmark``: "fit_regularization".
* ``authored``, ``punch``: per cutoff (``none``, ``1e-09``, …), the figures below; ``punch`` is
  absent when the mocap folder is (then ``notes`` says so).
  ``fit_mse_max_rad2``, the worst exemplar's mean squared error at the fitted samples;
  ``fit_err_max_rad``, the largest |fitted − sample| there; ``between_max_deg`` (punch only), the
  largest |fit − the segment retargeted at 3 kHz|, the error between the fitted samples (what
  tests/shared/test_mocap_fit.py bounds by 2°); ``coef_max``, the largest |coefficient|;
  ``cross_cpu_coef_max`` and ``cross_cpu_traj_max_rad``, the largest |Δ coefficient| and |Δ joint
  angle| (on 2001 normalized times) between the fit in this process and the fit of the *same
  samples* in a child process on numpy's and OpenBLAS's AVX2 code paths (tests/cpu_paths.py).
* ``cross_cpu``: the child's settings (empty: this CPU has no AVX-512, both ran the same kernels
  and the cross-CPU figures are 0).
* ``notes``: what was left out and why.
* ``quick``: true for ``--quick`` (the jab, two punch segments, cutoffs none and 1e-7).

Run: ``.venv/bin/python benchmarks/fit_regularization.py [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "models" / "primitives"))

from shared import ares, rbf  # noqa: E402
from shared.mocap import mocap_dir  # noqa: E402

PUNCH = REPO / "models" / "primitives" / "segments" / "punch.json"
CUTOFFS = (None, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5)
DENSE = np.linspace(0.0, 1.0, 2001)


def authored_samples(only: tuple[str, ...] | None) -> list[tuple[np.ndarray, np.ndarray]]:
    import author
    from shared.robot import Robot

    robot = Robot.load()
    clearance = author.arm_clearance(robot)
    guard = author.solve_guard(robot, clearance)
    tau = np.linspace(0.0, 1.0, author.SAMPLES)
    samples = []
    for tech in author.TECHNIQUES:
        if only is not None and tech.name not in only:
            continue
        index = author.dof_index(robot, author.technique_dofs(tech))
        for target in author.grid(tech):
            full, _ = author.exemplar_path(robot, tech, guard, target, clearance)
            samples.append((tau, full[:, index]))
    return samples


def punch_samples(count: int | None) -> tuple[list, list]:
    """(t, angles) of each segment at the file's 1 kHz, and the same at 3 kHz (between the samples)."""
    from shared.mocap.retarget import Retargeter
    from shared.mocap.segments import SegmentFile, cut_segment

    spec = SegmentFile.load(PUNCH)
    rt = Retargeter()
    cols = [ares.DOF_NAMES.index(d) for d in spec.dofs]
    fitted, dense = [], []
    for seg in spec.segments[:count]:
        q, times, _, _ = cut_segment(seg, spec, mocap_dir(), rt)
        fitted.append((rbf.normalize_time(times), q[:, cols]))
        q3, t3, _, _ = cut_segment(seg, spec.model_copy(update={"resample_hz": 3000.0}), mocap_dir(), rt)
        dense.append((rbf.normalize_time(t3), q3[:, cols]))
    return fitted, dense


def fit_all(samples: list, cutoffs) -> list[list[np.ndarray]]:
    return [[rbf.fit_coefficients(t, v, rbf.DEFAULT_RBF_COUNT, rcond=c) for t, v in samples] for c in cutoffs]


def figures(samples: list, fits: list, child_fits: list, dense: list | None) -> dict:
    mse, err, between, cmax, dc, dq = [], [], [], [], [], []
    for i, ((t, v), a, b) in enumerate(zip(samples, fits, child_fits)):
        residual = rbf.evaluate(a, t) - v
        mse.append(float(np.mean(residual**2)))
        err.append(float(np.abs(residual).max()))
        cmax.append(float(np.abs(a).max()))
        dc.append(float(np.abs(a - b).max()))
        dq.append(float(np.abs(rbf.evaluate(a, DENSE) - rbf.evaluate(b, DENSE)).max()))
        if dense is not None:
            t3, v3 = dense[i]
            between.append(float(np.degrees(np.abs(rbf.evaluate(a, t3) - v3).max())))
    out = {"fit_mse_max_rad2": max(mse), "fit_err_max_rad": max(err), "coef_max": max(cmax),
           "cross_cpu_coef_max": max(dc), "cross_cpu_traj_max_rad": max(dq)}
    if dense is not None:
        out["between_max_deg"] = max(between)
    return {k: float(f"{v:.3g}") for k, v in out.items()}


def child(path_in: Path, path_out: Path) -> int:
    """Fit the samples stored by the parent with the cutoffs it names (run on the AVX2 paths)."""
    data = np.load(path_in, allow_pickle=False)
    cutoffs = [None if c == 0 else float(c) for c in data["cutoffs"]]
    results = {}
    for name in ("authored", "punch"):
        n = int(data[f"{name}_count"])
        samples = [(data[f"{name}_t{i}"], data[f"{name}_v{i}"]) for i in range(n)]
        for c_i, fits in enumerate(fit_all(samples, cutoffs)):
            for i, a in enumerate(fits):
                results[f"{name}_{c_i}_{i}"] = a
    np.savez(path_out, **results)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="the jab, two punch segments, cutoffs none and 1e-7")
    parser.add_argument("--child", nargs=2, type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return child(*args.child)
    from tests.cpu_paths import forced_avx2_env

    cutoffs = (None, 1e-7) if args.quick else CUTOFFS
    sets = {"authored": (authored_samples(("jab",) if args.quick else None), None)}
    notes = []
    if mocap_dir().is_dir():
        sets["punch"] = punch_samples(2 if args.quick else None)
    else:
        notes.append(f"punch left out: {mocap_dir()} is missing")
    env = forced_avx2_env()
    with tempfile.TemporaryDirectory() as tmp:
        stored = {"cutoffs": np.array([0.0 if c is None else c for c in cutoffs])}
        for name in ("authored", "punch"):
            samples = sets.get(name, ([], None))[0]
            stored[f"{name}_count"] = np.array(len(samples))
            for i, (t, v) in enumerate(samples):
                stored[f"{name}_t{i}"], stored[f"{name}_v{i}"] = t, v
        np.savez(Path(tmp) / "in.npz", **stored)
        subprocess.run([sys.executable, __file__, "--child", str(Path(tmp) / "in.npz"), str(Path(tmp) / "out.npz")],
                       env={**os.environ, **env}, check=True)
        theirs = np.load(Path(tmp) / "out.npz")
        result: dict = {"benchmark": "fit_regularization", "cross_cpu": env, "notes": notes}
        for name, (samples, dense) in sets.items():
            result[name] = {}
            for c_i, (cutoff, fits) in enumerate(zip(cutoffs, fit_all(samples, cutoffs))):
                child_fits = [theirs[f"{name}_{c_i}_{i}"] for i in range(len(samples))]
                result[name]["none" if cutoff is None else f"{cutoff:g}"] = figures(samples, fits, child_fits, dense)
    result["quick"] = args.quick
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
