import numpy as np
import pytest

from shared import rbf


def smooth(n: int, dofs: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)[:, None]
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    a, b = rng.uniform(-1.8, 1.8, (2, dofs))
    return a + (b - a) * s + 0.2 * np.sin(np.pi * t * rng.integers(1, 3, dofs))


def test_centers_and_width_follow_eqs_1_and_2():
    c = rbf.rbf_centers(25)
    assert c[0] == 0.0 and c[-1] == 1.0 and np.allclose(np.diff(c), 1 / 24)
    assert rbf.rbf_width(25) == pytest.approx(1 / 48)


def test_basis_rows_sum_to_one_and_match_eq_3():
    t = np.linspace(0, 1, 37)
    X = rbf.basis_matrix(t, 25)
    assert X.shape == (37, 25)
    np.testing.assert_allclose(X.sum(axis=1), 1.0, atol=1e-12)
    phi = np.exp(-((t[:, None] - rbf.rbf_centers(25)) ** 2) / rbf.rbf_width(25))
    np.testing.assert_allclose(X, phi / phi.sum(axis=1, keepdims=True), rtol=1e-12)


@pytest.mark.parametrize("n", [100, 250, 500])
def test_25_rbfs_fit_smooth_trajectories_within_1e6_rad2(n):
    y = smooth(n, 12, seed=n)
    t = np.linspace(0, 1, n)
    coeffs = rbf.fit_coefficients(t, y, 25)
    assert coeffs.shape == (12, 25)
    mse = ((rbf.evaluate(coeffs, t) - y) ** 2).mean(axis=0)
    assert mse.max() <= 1e-6


def test_10_rbfs_are_measurably_worse():
    y = smooth(300, 12, seed=3)
    t = np.linspace(0, 1, 300)
    mse = {k: ((rbf.evaluate(rbf.fit_coefficients(t, y, k), t) - y) ** 2).mean() for k in (10, 25)}
    assert mse[10] > 1e6 * mse[25]  # measured 1.0e7: 1.4e-8 against 1.4e-15 rad²


def test_normalize_time_and_fit_trajectory():
    times = np.linspace(2.0, 2.6, 61)
    np.testing.assert_allclose(rbf.normalize_time(times)[[0, -1]], [0, 1])
    coeffs, duration = rbf.fit_trajectory(times, smooth(61, 2))
    assert duration == pytest.approx(0.6) and coeffs.shape == (2, 25)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: rbf.normalize_time(np.array([0.0, 0.2, 0.1])), "strictly increasing"),
        (lambda: rbf.fit_coefficients(np.linspace(0, 1, 10), np.zeros(10), 25), "at least k=25"),
        (lambda: rbf.fit_coefficients(np.linspace(0, 1, 50), np.full(50, np.nan)), "NaN"),
        (lambda: rbf.fit_coefficients(np.linspace(0, 1, 40), np.zeros((50, 2))), "40 times but 50"),
        (lambda: rbf.basis_matrix(np.zeros((2, 2))), "1-D"),
        (lambda: rbf.rbf_centers(1), "integer ≥ 2"),
    ],
)
def test_bad_inputs_raise_clear_errors(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_coefficients_stay_well_scaled_on_dense_segments():
    # Dense samples (like 1 kHz-resampled mocap): a truncated fit (rcond=1e-5; the nearest singular
    # values are 3.1e-5 and 9.4e-6 of the largest, so the cut is not at the edge of one) keeps the
    # coefficients near the joint angles and the trajectory within 1e-9 rad² of the samples, and
    # it follows the default fit's trajectory, whatever the default's coefficients are.
    t = np.linspace(0, 1, 1000)
    y = smooth(1000, 12, seed=9)
    truncated = rbf.fit_coefficients(t, y, 25, rcond=1e-5)
    assert np.abs(truncated).max() < 2 * np.abs(y).max()  # measured 2.90 rad against |y| ≤ 1.79 rad
    assert ((rbf.evaluate(truncated, t) - y) ** 2).mean(axis=0).max() < 1e-9  # measured 7.8e-10 rad²
    dense = np.linspace(0, 1, 7919)
    default = rbf.evaluate(rbf.fit_coefficients(t, y, 25), dense)
    assert np.abs(rbf.evaluate(truncated, dense) - default).max() < 2e-4  # measured 1.5e-4 rad
    # On noisy samples (σ = 0.01 rad) the truncated fit stays bounded and smooths the noise away:
    # within 3e-6 rad² of the noise-free curve (measured 2.3e-6), against the noise's 1e-4.
    noisy = y[:, :4] + np.random.default_rng(5).normal(0, 0.01, (1000, 4))
    smoothed = rbf.fit_coefficients(t, noisy, 25, rcond=1e-5)
    assert np.abs(smoothed).max() < 25 * np.abs(y).max()  # measured 34 rad (19x); the exact fit: 6.5e6
    assert ((rbf.evaluate(smoothed, t) - y[:, :4]) ** 2).mean(axis=0).max() < 3e-6
