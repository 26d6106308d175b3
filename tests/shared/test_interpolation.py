import numpy as np
import pytest

from shared.interpolation import AdverbInterpolator, InterpolationError, OutOfRangeError, wendland_c2

GRID = np.array([[x, y] for x in (-0.2, 0.0, 0.2) for y in (1.2, 1.4, 1.6)])


def test_exemplars_are_reproduced_exactly():
    rng = np.random.default_rng(1)
    points = np.column_stack([GRID, 0.4 + rng.uniform(0, 0.05, 9)])
    values = rng.normal(size=(9, 300))
    interp = AdverbInterpolator(points, values)
    for p, v in zip(points, values):
        np.testing.assert_allclose(interp(p), v, atol=1e-10)
        w = interp.weights(p)
        assert np.abs(w - (np.abs(w) > 0.5)).max() <= 1e-10


def test_linear_functions_of_the_adverbs_are_reproduced_everywhere():
    rng = np.random.default_rng(2)
    B = rng.normal(size=(3, 40))
    values = np.column_stack([np.ones(9), GRID]) @ B
    interp = AdverbInterpolator(GRID, values)
    for _ in range(50):
        p = rng.uniform([-0.2, 1.2], [0.2, 1.6])
        np.testing.assert_allclose(interp(p), np.concatenate([[1.0], p]) @ B, atol=1e-10)


def test_weights_sum_to_one():
    interp = AdverbInterpolator(GRID, np.eye(9))
    for p in ([0.05, 1.33], [-0.19, 1.59], [0.0, 1.4]):
        assert interp.weights(np.array(p)).sum() == pytest.approx(1.0, abs=1e-12)


def test_degenerate_axis_is_tolerated_within_margin():
    points = np.column_stack([np.full(9, 0.45), GRID])
    interp = AdverbInterpolator(points, np.arange(9.0))
    assert np.isfinite(interp(np.array([0.46, 0.1, 1.3]))).all()
    with pytest.raises(OutOfRangeError, match="adverb_0"):
        interp(np.array([0.9, 0.1, 1.3]))


def test_wendland_kernel_shape():
    assert wendland_c2(np.array([0.0]))[0] == 1.0
    assert wendland_c2(np.array([1.0, 2.0])).tolist() == [0.0, 0.0]


@pytest.mark.parametrize(
    "points, values, message",
    [
        (GRID[:1], np.zeros((1, 3)), "at least 2 exemplars"),
        (np.vstack([GRID, GRID[:1]]), np.zeros((10, 3)), "same adverb point"),
        (np.where(GRID == 0.0, np.nan, GRID), np.zeros((9, 3)), "NaN"),
        (GRID, np.full((9, 3), np.nan), "NaN"),
        (GRID, np.zeros((8, 3)), "match 9 exemplars"),
        (GRID[:, 0], np.zeros((9, 3)), "shape"),
    ],
)
def test_bad_exemplars_raise(points, values, message):
    with pytest.raises(InterpolationError, match=message):
        AdverbInterpolator(points, values)


def test_bad_queries_raise():
    interp = AdverbInterpolator(GRID, np.zeros((9, 4)), adverb_names=["target_y", "target_z"])
    with pytest.raises(OutOfRangeError, match=r"target_z=3 is outside the exemplar range \[1.2, 1.6\]"):
        interp(np.array([0.0, 3.0]))
    with pytest.raises(InterpolationError, match="NaN"):
        interp(np.array([np.nan, 1.4]))
    with pytest.raises(InterpolationError, match="shape"):
        interp(np.array([0.0, 1.4, 2.0]))
    with pytest.raises(InterpolationError, match="out must be"):
        interp(np.array([0.0, 1.4]), out=np.zeros(3))
    assert interp.range_violation(np.array([0.0, 1.45])) is None


def test_weights_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    points = np.column_stack([np.full(9, 0.45), GRID])  # a degenerate first axis: zero column
    interp = AdverbInterpolator(points, rng.normal(size=(9, 4)))
    h = 1e-6
    for _ in range(20):
        p = np.array([0.45, *rng.uniform([-0.22, 1.18], [0.22, 1.62])])
        w, dw = interp.weights_jacobian(p)
        np.testing.assert_allclose(w, interp.weights(p), atol=1e-14)
        assert dw.shape == (9, 3)
        np.testing.assert_array_equal(dw[:, 0], 0.0)
        for a in (1, 2):
            e = np.zeros(3)
            e[a] = h
            numeric = (interp.weights(p + e) - interp.weights(p - e)) / (2 * h)
            np.testing.assert_allclose(dw[:, a], numeric, atol=1e-6)
        np.testing.assert_allclose(dw.sum(axis=0), 0.0, atol=1e-9)  # weights always sum to 1
    with pytest.raises(OutOfRangeError):
        interp.weights_jacobian(np.array([0.45, 5.0, 1.4]))
