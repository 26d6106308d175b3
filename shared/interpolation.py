"""Verbs-and-Adverbs interpolation between exemplars, in cardinal form.

Rose, Bodenheimer & Cohen (1998) blend exemplars with a linear least-squares fit in adverb space
plus radial basis functions on the residuals; Rose, Sloan & Cohen (2001) rewrite it in *cardinal*
form: one weight per exemplar, ``w_i(p)``, with ``w_i(p_j) = δ_ij``. A call then costs
Θ(N·S + N² + N·M) for N exemplars, S adverbs and M values, and any per-exemplar quantity
(RBF coefficients, durations) blends with the same weights.

Choices (documented because the papers leave them open):

* Adverbs are rescaled per axis to [0, 1] over the exemplars' range, so axes in different units
  weigh the same. An axis on which every exemplar has the same value is *degenerate*: it takes no
  part in the fit, and a query may deviate from it by at most ``max_extrapolation`` × the largest
  span (in adverb units).
* Radial kernel: Wendland's C² function ``ψ(r) = (1 − r)⁴ (4r + 1)`` for r < 1, else 0, with
  r = distance / radius in the rescaled space. It is positive definite in up to 3 dimensions, so
  the residual system is solvable for any set of distinct exemplars (the cubic B-spline of
  the 1998 paper is not guaranteed to be). Radius = 2 × the largest nearest-neighbour distance
  between exemplars, so every exemplar's support reaches its neighbours.
* Queries further than ``max_extrapolation`` (fraction of each axis span, default 0.25) outside
  the exemplar range raise :class:`OutOfRangeError`.

Usage::

    interp = AdverbInterpolator(adverb_points, values)   # (N, S), (N, M)
    blended = interp(p)                                   # (M,)
    weights = interp.weights(p)                           # (N,), sums to 1
    w, dw = interp.weights_jacobian(p)                    # (N,), (N, S): dw[i, a] = ∂w_i/∂p_a
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

DEFAULT_MAX_EXTRAPOLATION = 0.25
_DUPLICATE_TOL = 1e-9
_DEGENERATE_TOL = 1e-9
_F64 = np.dtype(np.float64)
# Fast-math without the no-NaN/no-inf assumptions, so the finiteness checks stay meaningful.
_FAST = {"contract", "reassoc", "arcp", "nsz", "afn"}

# Layout of the packed parameter vector handed to the compiled kernel (one array = one cheap
# argument for numba's dispatcher): header, then the arrays below, in order.
_H_N, _H_S, _H_M, _H_RADIUS, _H_MARGIN, _HEADER = 0, 1, 2, 3, 4, 5


class InterpolationError(ValueError):
    """Exemplars or queries that cannot be interpolated."""


class OutOfRangeError(InterpolationError):
    """A query point far outside the exemplars' adverb range."""


def wendland_c2(r: np.ndarray) -> np.ndarray:
    """Wendland's compactly supported C² kernel ψ(r) = (1 − r)⁴(4r + 1) on [0, 1), 0 beyond."""
    r = np.asarray(r, dtype=np.float64)
    s = np.clip(1.0 - r, 0.0, None)
    return s**4 * (4.0 * r + 1.0)


class AdverbInterpolator:
    """Cardinal Verbs-and-Adverbs interpolation of per-exemplar value vectors."""

    def __init__(
        self,
        adverbs: np.ndarray,
        values: np.ndarray,
        *,
        adverb_names: Sequence[str] | None = None,
        max_extrapolation: float = DEFAULT_MAX_EXTRAPOLATION,
    ) -> None:
        points = np.asarray(adverbs, dtype=np.float64)
        vals = np.asarray(values, dtype=np.float64)
        if points.ndim != 2:
            raise InterpolationError(f"adverbs must have shape (exemplars, adverbs), got {points.shape}")
        n, s = points.shape
        if vals.ndim == 1:
            vals = vals[:, None]
        if vals.ndim != 2 or vals.shape[0] != n:
            raise InterpolationError(f"values must have shape ({n}, M) to match {n} exemplars, got {np.shape(values)}")
        if n < 2:
            raise InterpolationError(f"need at least 2 exemplars to interpolate, got {n}")
        if s < 1:
            raise InterpolationError("need at least one adverb")
        if not np.all(np.isfinite(points)):
            raise InterpolationError("exemplar adverbs contain NaN or inf")
        if not np.all(np.isfinite(vals)):
            raise InterpolationError("exemplar values contain NaN or inf")
        if not (0.0 <= max_extrapolation < 10.0):
            raise InterpolationError(f"max_extrapolation must be in [0, 10), got {max_extrapolation}")
        self.names = list(adverb_names) if adverb_names is not None else [f"adverb_{i}" for i in range(s)]
        if len(self.names) != s:
            raise InterpolationError(f"{len(self.names)} adverb names for {s} adverbs")

        self.lower = points.min(axis=0)
        self.upper = points.max(axis=0)
        span = self.upper - self.lower
        largest = float(span.max())
        if largest <= 0.0:
            raise InterpolationError("all exemplars share the same adverb point")
        active = span > _DEGENERATE_TOL * max(largest, 1.0)
        # A degenerate axis is measured against the largest span when range-checking.
        scale = np.where(active, span, largest)
        unit = (points - self.lower) / scale
        unit_active = unit[:, active]

        diff = unit_active[:, None, :] - unit_active[None, :, :]
        dist = np.sqrt((diff**2).sum(axis=-1))
        np.fill_diagonal(dist, np.inf)
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        if dist[i, j] < _DUPLICATE_TOL:
            raise InterpolationError(f"exemplars {i} and {j} have the same adverb point {points[i].tolist()}")
        radius = 2.0 * float(dist.min(axis=1).max())
        np.fill_diagonal(dist, 0.0)

        # Linear part: least-squares affine fit of the identity (cardinal targets) over adverbs.
        design = np.hstack([np.ones((n, 1)), unit_active])  # (N, S_active + 1)
        linear, *_ = np.linalg.lstsq(design, np.eye(n), rcond=None)  # (S_active + 1, N)
        residual = np.eye(n) - design @ linear
        # Radial part: kernel weights that carry each cardinal residual exactly through the exemplars.
        kernel = wendland_c2(dist / radius)
        radial = np.linalg.solve(kernel, residual)  # (N, N)

        linear_full = np.zeros((s + 1, n))
        linear_full[0] = linear[0]
        linear_full[1:][active] = linear[1:]
        self._n, self._s, self._m = n, s, vals.shape[1]
        self._active = active
        self._scale = scale
        self._radius = radius
        self._max_extrapolation = float(max_extrapolation)
        self._values = np.ascontiguousarray(vals)
        self._out_shape = (vals.shape[1],)
        header = np.array([n, s, vals.shape[1], radius, max_extrapolation], dtype=np.float64)
        self._blob = np.ascontiguousarray(
            np.concatenate(
                [
                    header,
                    self.lower,
                    1.0 / scale,
                    active.astype(np.float64),
                    linear_full.ravel(),
                    radial.ravel(),
                    unit.ravel(),
                    self._values.ravel(),
                ]
            )
        )

    @property
    def exemplar_count(self) -> int:
        return self._n

    @property
    def adverb_count(self) -> int:
        return self._s

    @property
    def value_count(self) -> int:
        return self._m

    @property
    def radius(self) -> float:
        """Kernel radius in the rescaled adverb space."""
        return self._radius

    @property
    def active(self) -> np.ndarray:
        """(S,) bool: adverb axes the exemplars span (a degenerate axis does not change the weights)."""
        return self._active.copy()

    @property
    def kernel_data(self) -> np.ndarray:
        """The packed arrays the compiled kernels read, for callers' own numba code
        (:func:`cardinal_weights_jacobian`). Read-only by contract."""
        return self._blob

    def range_violation(self, p: np.ndarray) -> str | None:
        """None if p may be interpolated, else a sentence saying which adverb is out of range."""
        p = self._check_point(p)
        unit = (p - self.lower) / self._scale
        m = self._max_extrapolation
        for axis in range(self._s):
            low, high = (-m, 1.0 + m) if self._active[axis] else (-m, m)
            if not (low - 1e-12 <= unit[axis] <= high + 1e-12):
                lo, hi = self.lower[axis], self.upper[axis]
                return (
                    f"{self.names[axis]}={p[axis]:.4g} is outside the exemplar range "
                    f"[{lo:.4g}, {hi:.4g}] by more than {m:.0%} of its span"
                    if self._active[axis]
                    else f"{self.names[axis]}={p[axis]:.4g} differs from the exemplars' fixed value "
                    f"{lo:.4g} by more than {m:.0%} of the largest adverb span"
                )
        return None

    def weights(self, p: np.ndarray) -> np.ndarray:
        """Cardinal weights (N,) of the exemplars at adverb point p; they sum to 1."""
        point = np.ascontiguousarray(self._as_point(p))
        w = np.empty(self._n)
        self._raise_for(_cardinal_weights(self._blob, point, w), point)
        return w

    def weights_jacobian(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cardinal weights (N,) at p and their derivatives (N, S) with respect to the adverbs
        (zero columns for degenerate axes); analytic, for fitting adverbs to observed motion."""
        point = np.ascontiguousarray(self._as_point(p))
        w = np.empty(self._n)
        dw = np.empty((self._n, self._s))
        self._raise_for(cardinal_weights_jacobian(self._blob, point, w, dw), point)
        return w, dw

    def __call__(self, p: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Blended values (M,) at adverb point p, written into ``out`` if given."""
        # Kept lean because it is benchmarked at ~2 µs: the compiled kernel has an explicit
        # float64-vector signature and checks the shapes itself, so the common case costs one
        # dispatch; anything else (lists, ints, wrong shapes) takes the slow path below.
        if out is None:
            out = np.empty(self._m)
        try:
            status = _cardinal_blend(self._blob, p, out)
        except TypeError:
            p = self._as_point(p)
            if not (isinstance(out, np.ndarray) and out.dtype == _F64 and out.shape == self._out_shape):
                raise InterpolationError(f"out must be a float64 array of shape ({self._m},)") from None
            status = _cardinal_blend(self._blob, p, np.ascontiguousarray(out))
        if status:
            self._raise_for(status, p)
        return out

    def _as_point(self, p: np.ndarray) -> np.ndarray:
        # Fast path for the common case (a float64 vector) keeps a call within a couple of µs.
        p = np.ascontiguousarray(p, dtype=np.float64)
        if p.shape != (self._s,):
            raise InterpolationError(f"adverb point must have shape ({self._s},), got {p.shape}")
        return p

    def _raise_for(self, status: int, point: np.ndarray) -> None:
        if status == 3:
            raise InterpolationError(f"adverb point must have shape ({self._s},), got {np.shape(point)}")
        if status == 4:
            raise InterpolationError(f"out must be a float64 array of shape ({self._m},)")
        if status == 1:
            raise InterpolationError(f"adverb point contains NaN or inf: {point.tolist()}")
        if status == 2:
            raise OutOfRangeError(self.range_violation(point) or "adverb point out of range")

    def _check_point(self, p: np.ndarray) -> np.ndarray:
        point = np.asarray(p, dtype=np.float64)
        if point.shape != (self._s,):
            raise InterpolationError(f"adverb point must have shape ({self._s},), got {point.shape}")
        if not np.all(np.isfinite(point)):
            raise InterpolationError(f"adverb point contains NaN or inf: {point.tolist()}")
        return point


@numba.njit(cache=True)
def _values_offset(blob: np.ndarray) -> int:
    n = int(blob[_H_N])
    s = int(blob[_H_S])
    return _HEADER + 3 * s + (s + 1) * n + n * n + n * s


@numba.njit(cache=True, inline="always")
def _layout(blob: np.ndarray) -> tuple[int, int, int, int, int, int, int, int]:
    """(n, s, and the offsets of lower, 1/scale, active, linear, radial, unit) in the packed blob."""
    n = int(blob[_H_N])
    s = int(blob[_H_S])
    o_lower = _HEADER
    o_inv = o_lower + s
    o_active = o_inv + s
    o_linear = o_active + s
    o_radial = o_linear + (s + 1) * n
    o_unit = o_radial + n * n
    return n, s, o_lower, o_inv, o_active, o_linear, o_radial, o_unit


@numba.njit(cache=True, inline="always", fastmath=_FAST)
def _unit_distance(blob: np.ndarray, u: np.ndarray, j: int, s: int, o_unit: int, o_active: int) -> float:
    """Distance in the rescaled adverb space from u to exemplar j over the active axes."""
    d2 = 0.0
    for a in range(s):
        d = (u[a] - blob[o_unit + j * s + a]) * blob[o_active + a]
        d2 += d * d
    return np.sqrt(d2)


@numba.njit("int64(float64[::1], float64[::1], float64[::1])", cache=True, fastmath=_FAST)
def _cardinal_weights(blob: np.ndarray, p: np.ndarray, w: np.ndarray) -> int:
    """Cardinal weights of the exemplars at p into w. Returns 0 ok, 1 non-finite, 2 out of range."""
    n, s, o_lower, o_inv, o_active, o_linear, o_radial, o_unit = _layout(blob)
    radius = blob[_H_RADIUS]
    margin = blob[_H_MARGIN]

    u = np.empty(s)
    for a in range(s):
        if not np.isfinite(p[a]):
            return 1
        u[a] = (p[a] - blob[o_lower + a]) * blob[o_inv + a]
        active = blob[o_active + a] > 0.5
        hi = 1.0 + margin if active else margin
        if u[a] < -margin - 1e-12 or u[a] > hi + 1e-12:
            return 2

    # Branch-free: a degenerate axis has an all-zero linear row and a zero "active" factor.
    for i in range(n):
        w[i] = blob[o_linear + i]
    for a in range(s):
        row = o_linear + (a + 1) * n
        ua = u[a]
        for i in range(n):
            w[i] += blob[row + i] * ua
    for j in range(n):
        r = _unit_distance(blob, u, j, s, o_unit, o_active) / radius
        if r < 1.0:
            q = 1.0 - r
            k = q * q * q * q * (4.0 * r + 1.0)
            row = o_radial + j * n
            for i in range(n):
                w[i] += k * blob[row + i]
    return 0


@numba.njit("int64(float64[::1], float64[::1], float64[::1], float64[:, ::1])", cache=True, fastmath=_FAST)
def cardinal_weights_jacobian(blob: np.ndarray, p: np.ndarray, w: np.ndarray, dw: np.ndarray) -> int:
    """Weights w (N,) at p as :func:`_cardinal_weights`, and dw (N, S) = ∂w/∂p (same status codes).

    With u = (p − lower)·inv: ∂w_i/∂p_a = inv_a · (linear[a+1, i] + Σ_j ψ'(r_j) ∂r_j/∂u_a · radial[j, i]),
    and ψ'(r) ∂r/∂u_a = −20 (1 − r)³ (u_a − u_ja) / radius² on active axes (no singularity at r = 0).
    """
    status = _cardinal_weights(blob, p, w)
    if status != 0:
        return status
    n, s, o_lower, o_inv, o_active, o_linear, o_radial, o_unit = _layout(blob)
    radius = blob[_H_RADIUS]
    u = np.empty(s)
    for a in range(s):
        u[a] = (p[a] - blob[o_lower + a]) * blob[o_inv + a]
    for a in range(s):
        row = o_linear + (a + 1) * n
        for i in range(n):
            dw[i, a] = blob[row + i]
    inv_r2 = 1.0 / (radius * radius)
    for j in range(n):
        r = _unit_distance(blob, u, j, s, o_unit, o_active) / radius
        if r < 1.0:
            q = 1.0 - r
            scale = -20.0 * q * q * q * inv_r2
            row = o_radial + j * n
            for a in range(s):
                g = scale * (u[a] - blob[o_unit + j * s + a]) * blob[o_active + a]
                if g != 0.0:
                    for i in range(n):
                        dw[i, a] += g * blob[row + i]
    for a in range(s):
        inv = blob[o_inv + a] * blob[o_active + a]
        for i in range(n):
            dw[i, a] *= inv
    return 0


@numba.njit("int64(float64[::1], float64[::1], float64[::1])", cache=True, fastmath=_FAST)
def _cardinal_blend(blob: np.ndarray, p: np.ndarray, out: np.ndarray) -> int:
    """Blend of the exemplar values at p into out (M,).

    Returns 0 ok, 1 non-finite point, 2 out of range, 3 wrong point length, 4 wrong out length.
    """
    n = int(blob[_H_N])
    m = int(blob[_H_M])
    if p.shape[0] != int(blob[_H_S]):
        return 3
    if out.shape[0] != m:
        return 4
    w = np.empty(n)
    status = _cardinal_weights(blob, p, w)
    if status != 0:
        return status
    o_values = _values_offset(blob)
    values = blob[o_values: o_values + n * m].reshape((n, m))
    for c in range(m):
        out[c] = 0.0
    # Row-wise accumulation over contiguous rows vectorizes well.
    for i in range(n):
        wi = w[i]
        row = values[i]
        for c in range(m):
            out[c] += wi * row[c]
    return 0
