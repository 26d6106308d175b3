"""Normalized Gaussian radial basis functions for joint-angle trajectories (paper §III-A, eqs. 1–6).

A trajectory of one DOF is time-normalized to [0, 1] and stored as k coefficients A so that
``y(t) ≈ Σ_j A_j · X_j(t)`` with X the row-normalized basis of eq. 4. Everything here is batched
over DOFs: coefficient arrays have shape ``(dofs, k)`` and trajectories ``(samples, dofs)``.

Usage::

    t = normalize_time(timestamps)              # (n,) in [0, 1]
    coeffs = fit_coefficients(t, angles, k=25)  # angles (n, dofs) -> (dofs, k)
    angles_hat = evaluate(coeffs, t)            # (n, dofs)
"""

from __future__ import annotations

import numpy as np
import numba

DEFAULT_RBF_COUNT = 25
#: Relative singular-value cutoff of the least-squares fit. None = numpy's machine-precision
#: default, the exact minimum-norm solution of eq. 6 — chosen (issue 11) over a regularized fit.
#: The basis of eqs. 1–4 is badly conditioned (κ ≈ 8e9 for k = 25, because σ is used unsquared
#: and neighbouring kernels overlap a lot), so the exact solution has large cancelling
#: coefficients (up to 6e3 for the authored primitives, 1.3e7 for the 1 kHz mocap punch) whose
#: low digits are rounding noise: another CPU's BLAS moves them by up to 2e-5 / 3e-2, while the
#: trajectories move by ≤ 1.3e-12 / 1.7e-9 rad. A cutoff (rcond=1e-7) would bound them (≤ 98 /
#: 2.2e4) and calm the noise, at the price of fit error (authored max 4.5e-7 → 7.8e-6 rad; punch
#: MSE 1.6e-6 → 3.5e-6 rad², between-sample error 1.2° → 1.5°). Since nothing reads
#: coefficients except through the trajectory they give (files are compared by trajectories,
#: shared.primitive.Primitive.differences), the exact fit is kept; measured figures are in
#: docs/primitives-controller.md and docs/mocap.md (benchmarks/fit_regularization.py).
DEFAULT_RCOND: float | None = None


def rbf_centers(k: int) -> np.ndarray:
    """Eq. 1: k centers equally spaced over [0, 1], center_j = (j-1)/(k-1)."""
    _check_k(k)
    return np.arange(k, dtype=np.float64) / (k - 1)


def rbf_width(k: int) -> float:
    """Eq. 2: σ = 1 / (2(k-1)); used as the divisor in eq. 3 (not squared, as in the paper)."""
    _check_k(k)
    return 1.0 / (2.0 * (k - 1))


def basis_matrix(t: np.ndarray, k: int = DEFAULT_RBF_COUNT) -> np.ndarray:
    """Eqs. 3–4: the (n, k) matrix X_ij = φ_j(t_i) / Σ_l φ_l(t_i), each row summing to 1."""
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"times must be a 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("times contain NaN or inf")
    out = np.empty((t.shape[0], k), dtype=np.float64)
    _basis_into(t, rbf_centers(k), rbf_width(k), out)
    return out


@numba.njit(cache=True, fastmath=False)
def _basis_into(t: np.ndarray, centers: np.ndarray, sigma: float, out: np.ndarray) -> None:
    k = centers.shape[0]
    for i in range(t.shape[0]):
        total = 0.0
        for j in range(k):
            d = t[i] - centers[j]
            v = np.exp(-(d * d) / sigma)
            out[i, j] = v
            total += v
        for j in range(k):
            out[i, j] /= total


def normalize_time(times: np.ndarray) -> np.ndarray:
    """Map strictly increasing sample times (any unit) onto [0, 1]."""
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.shape[0] < 2:
        raise ValueError(f"need a 1-D array of at least 2 sample times, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        raise ValueError("sample times contain NaN or inf")
    if np.any(np.diff(times) <= 0):
        raise ValueError("sample times must be strictly increasing")
    return (times - times[0]) / (times[-1] - times[0])


def fit_coefficients(t: np.ndarray, values: np.ndarray, k: int = DEFAULT_RBF_COUNT,
                     rcond: float | None = DEFAULT_RCOND) -> np.ndarray:
    """Eqs. 5–6: least-squares RBF coefficients, shape (dofs, k), for values of shape (n, dofs).

    Solved with ``numpy.linalg.lstsq`` (SVD), never by forming (XᵀX)⁻¹; singular values below
    ``rcond`` × the largest are dropped (see DEFAULT_RCOND). A 1-D ``values`` is one DOF.
    """
    values = np.asarray(values, dtype=np.float64)
    one_dof = values.ndim == 1
    if one_dof:
        values = values[:, None]
    if values.ndim != 2:
        raise ValueError(f"values must have shape (samples, dofs), got {values.shape}")
    t = np.asarray(t, dtype=np.float64)
    if t.shape[0] != values.shape[0]:
        raise ValueError(f"{t.shape[0]} times but {values.shape[0]} samples of values")
    if values.shape[0] < k:
        raise ValueError(f"need at least k={k} samples to fit {k} RBFs, got {values.shape[0]}")
    if not np.all(np.isfinite(values)):
        raise ValueError("values contain NaN or inf")
    basis = basis_matrix(t, k)
    coeffs, *_ = np.linalg.lstsq(basis, values, rcond=rcond)
    coeffs = np.ascontiguousarray(coeffs.T)
    return coeffs[0] if one_dof else coeffs


def evaluate(coefficients: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Trajectory values at normalized times t: (len(t), dofs) for coefficients (dofs, k)."""
    coefficients = np.asarray(coefficients, dtype=np.float64)
    one_dof = coefficients.ndim == 1
    c2 = coefficients[None, :] if one_dof else coefficients
    if c2.ndim != 2:
        raise ValueError(f"coefficients must have shape (dofs, k), got {coefficients.shape}")
    values = basis_matrix(np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0), c2.shape[1]) @ c2.T
    return values[:, 0] if one_dof else values


def fit_trajectory(times: np.ndarray, values: np.ndarray, k: int = DEFAULT_RBF_COUNT,
                   rcond: float | None = DEFAULT_RCOND) -> tuple[np.ndarray, float]:
    """Time-normalize and fit a sampled trajectory; returns (coefficients, duration in the units of times)."""
    times = np.asarray(times, dtype=np.float64)
    t = normalize_time(times)
    return fit_coefficients(t, values, k, rcond), float(times[-1] - times[0])


def _check_k(k: int) -> None:
    if int(k) != k or k < 2:
        raise ValueError(f"the number of RBFs must be an integer ≥ 2, got {k!r}")
