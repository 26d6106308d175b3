"""Compiled core of the movement fit: the model of a primitive's movement over time and a bounded
Levenberg–Marquardt fit of its parameters θ = (adverbs p, start t₀, duration D) to observed frames.

The model, for DOF d at time t, with φ = clip((t − t₀)/D, 0, 1) and B(φ) the RBF basis (eq. 4)::

    q_d(t) = Σ_c C_dc(p) B_c(φ) + s(φ) Σ_{a ∈ depth axes} (p_a − base_a) V_ad(p)

C(p) = Σ_i w_i(p) C_i is the cardinal blend of the exemplars' coefficients — the interpolator's
output, ``Primitive.variation``. For an adverb axis the exemplars do not span (the strike depth of
the authored primitives: one value per file) there is no interpolation to fit; a *depth* axis
instead moves the end posture along V = Σ_i w_i V_i, the joint-space direction that moves the
effector along that axis (damped pseudo-inverse of its Jacobian at each exemplar's end), ramped in
by the minimum-jerk profile s(φ) — what the controller's IK refinement adds to a target request,
to first order (``shared/control/primitive_module.py``). Axis kinds: interpolated, depth, fixed.

θ layout: ``theta[:S]`` adverbs, ``theta[S]`` = t₀ (s, the stream's clock), ``theta[S + 1]`` = D (s),
and optionally ``theta[S + 2:]`` = an *end offset* (j,) rad, added to the end posture with the same
ramp s(φ): what the physics (contact, tracking) or any other deviation adds to the plan by the end.
It is only seen as s(φ) grows, so a prior keeps it near zero early in a movement; it must be the
last free parameters.
Residuals are radians; optional prior rows ``w_f (μ_f − θ_f)`` keep a barely observed parameter
(early in a movement) near a sensible value. All float64; the caller checks shapes once.
"""

from __future__ import annotations

import numba
import numpy as np

from shared.interpolation import cardinal_weights_jacobian

KIND_INTERPOLATED, KIND_DEPTH, KIND_FIXED = 0, 1, 2
#: ``stats`` layout written by :func:`fit`
S_COST, S_RMS, S_ITERATIONS, S_FRAMES = 0, 1, 2, 3
STATS = 4
#: status codes: 0 ok; 1 non-finite adverbs, 2 adverbs out of range (from the interpolator); 3 singular
OK, NON_FINITE, OUT_OF_RANGE, SINGULAR = 0, 1, 2, 3
# Fast-math without the no-NaN/no-inf assumptions (as shared.interpolation), so that dot
# products vectorize while non-finite results stay detectable.
_FAST = {"contract", "reassoc", "arcp", "nsz", "afn"}


@numba.njit(cache=True, inline="always")
def _min_jerk(phi: float) -> tuple[float, float]:
    """s(φ) = 10φ³ − 15φ⁴ + 6φ⁵ and ds/dφ."""
    return phi * phi * phi * (10.0 + phi * (-15.0 + 6.0 * phi)), 30.0 * phi * phi * (1.0 - phi) * (1.0 - phi)


@numba.njit(cache=True)
def basis(phi: float, centers: np.ndarray, inv_sigma: float, b: np.ndarray, db: np.ndarray) -> None:
    """Normalized Gaussian basis B(φ) of eqs. 3–4 and its derivative dB/dφ, into b and db (K,)."""
    k = centers.shape[0]
    total = 0.0
    for c in range(k):
        d = phi - centers[c]
        v = np.exp(-d * d * inv_sigma)
        b[c] = v
        total += v
    inv = 1.0 / total
    mean_g = 0.0
    for c in range(k):
        b[c] *= inv
        mean_g += b[c] * (-2.0 * (phi - centers[c]) * inv_sigma)
    for c in range(k):
        db[c] = b[c] * (-2.0 * (phi - centers[c]) * inv_sigma - mean_g)


@numba.njit(cache=True)
def blend(blob, coeffs, corr, kinds, p, C, V, dC, w, dw, jacobian=True) -> int:
    """C = Σ w_i C_i (j, K); V[a] = Σ w_i corr_i[a] (j,) on depth axes; dC[a] = Σ ∂w_i/∂p_a C_i
    on interpolated axes (only with ``jacobian``). Returns the interpolator's status (0 ok,
    1 non-finite, 2 out of range)."""
    status = cardinal_weights_jacobian(blob, p, w, dw)
    if status != 0:
        return status
    n, j, k = coeffs.shape
    s = kinds.shape[0]
    C[:, :] = 0.0
    V[:, :] = 0.0
    if jacobian:
        dC[:, :, :] = 0.0
    for i in range(n):
        wi = w[i]
        for d in range(j):
            for c in range(k):
                C[d, c] += wi * coeffs[i, d, c]
        for a in range(s):
            if kinds[a] == KIND_DEPTH:
                for d in range(j):
                    V[a, d] += wi * corr[i, a, d]
            elif jacobian and kinds[a] == KIND_INTERPOLATED:
                g = dw[i, a]
                if g != 0.0:
                    for d in range(j):
                        for c in range(k):
                            dC[a, d, c] += g * coeffs[i, d, c]
    return 0


@numba.njit(cache=True)
def angles(C, V, kinds, base, theta, phi, centers, inv_sigma, b, db, out) -> None:
    """Model angles (j,) at a clipped normalized time φ, for C and V from :func:`blend`."""
    j, k = C.shape
    s = kinds.shape[0]
    basis(phi, centers, inv_sigma, b, db)
    s_phi, _ = _min_jerk(phi)
    for d in range(j):
        acc = 0.0
        for c in range(k):
            acc += C[d, c] * b[c]
        out[d] = acc
    for a in range(s):
        if kinds[a] == KIND_DEPTH:
            delta = (theta[a] - base[a]) * s_phi
            for d in range(j):
                out[d] += delta * V[a, d]
    if theta.shape[0] > s + 2:  # the end offset
        for d in range(j):
            out[d] += s_phi * theta[s + 2 + d]


@numba.njit(cache=True)
def _scratch(coeffs, kinds):
    """The blend's outputs and the basis buffers: C (j, K), V (S, j), dC (S, j, K), w (N,), dw (N, S), b, db (K,)."""
    n, j, k = coeffs.shape
    s = kinds.shape[0]
    return (np.empty((j, k)), np.empty((s, j)), np.empty((s, j, k)), np.empty(n), np.empty((n, s)),
            np.empty(k), np.empty(k))


@numba.njit(cache=True)
def trajectory(blob, coeffs, corr, kinds, base, centers, inv_sigma, theta, times, out) -> int:
    """Model angles (len(times), j) at stream times for parameters θ; returns the blend status."""
    s = kinds.shape[0]
    C, V, dC, w, dw, b, db = _scratch(coeffs, kinds)
    status = blend(blob, coeffs, corr, kinds, theta[:s], C, V, dC, w, dw, False)
    if status != 0:
        return status
    t0, dur = theta[s], theta[s + 1]
    for m in range(times.shape[0]):
        phi = min(1.0, max(0.0, (times[m] - t0) / dur))
        angles(C, V, kinds, base, theta, phi, centers, inv_sigma, b, db, out[m])
    return 0


@numba.njit(cache=True, fastmath=_FAST)
def _stack(C, dC, kinds, free, G) -> int:
    """Rows of G (R, K): C's j rows, then dC's j rows for each free interpolated axis; returns R."""
    j = C.shape[0]
    r = 0
    for d in range(j):
        G[r] = C[d]
        r += 1
    for f in range(free.shape[0]):
        q = free[f]
        if q < kinds.shape[0] and kinds[q] == KIND_INTERPOLATED:
            for d in range(j):
                G[r] = dC[q, d]
                r += 1
    return r


@numba.njit(cache=True, fastmath=_FAST)
def _project(G, rows, b, out) -> None:
    """out[:rows] = G[:rows] @ b (contiguous dot products the compiler vectorizes)."""
    k = b.shape[0]
    for r in range(rows):
        acc = 0.0
        for c in range(k):
            acc += G[r, c] * b[c]
        out[r] = acc


@numba.njit(cache=True, fastmath=_FAST)
def _linearize(blob, coeffs, corr, kinds, base, centers, inv_sigma, times, frames, theta, free, prior_mu,
               prior_w, C, V, dC, w, dw, b, db, G, u, du, u0, u1, row, A, g) -> tuple[int, float, float]:
    """Residual cost Σ r² (data + prior), its data part, and JᵀJ (A), Jᵀr (g) over the free params.

    Per frame the basis is projected once onto the stacked rows of C and ∂C/∂p (``_stack``), so
    the work is a few contiguous dot products; frames before the start (φ = 0) or after the end
    (φ = 1) share one projection and have no time derivative.
    """
    s = kinds.shape[0]
    j = coeffs.shape[1]
    nf = free.shape[0]
    p = theta[:s]
    status = blend(blob, coeffs, corr, kinds, p, C, V, dC, w, dw)
    if status != 0:
        return status, np.inf, np.inf
    rows = _stack(C, dC, kinds, free, G)
    basis(0.0, centers, inv_sigma, b, db)
    _project(G, rows, b, u0)
    basis(1.0, centers, inv_sigma, b, db)
    _project(G, rows, b, u1)
    A[:, :] = 0.0
    g[:] = 0.0
    t0, dur = theta[s], theta[s + 1]
    data = 0.0
    offset = np.zeros(j)  # Σ over depth axes of (p_a − base_a) V_ad (+ the end offset): the end-posture offset
    for a in range(s):
        if kinds[a] == KIND_DEPTH:
            delta = p[a] - base[a]
            for d in range(j):
                offset[d] += delta * V[a, d]
    n_off = theta.shape[0] - (s + 2)
    if n_off > 0:
        for d in range(j):
            offset[d] += theta[s + 2 + d]
    nt = nf - n_off  # free parameters before the end offset (which are always free, last)
    for m in range(times.shape[0]):
        raw = (times[m] - t0) / dur
        inside = 0.0 < raw < 1.0
        if inside:
            phi = raw
            basis(phi, centers, inv_sigma, b, db)
            _project(G, rows, b, u)
            _project(G, j, db, du)
            proj = u
        elif raw <= 0.0:
            phi = 0.0
            proj = u0
        else:
            phi = 1.0
            proj = u1
        s_phi, ds_phi = _min_jerk(phi)
        for d in range(j):
            y = proj[d] + s_phi * offset[d]
            r = frames[m, d] - y
            data += r * r
            dy = du[d] + ds_phi * offset[d] if inside else 0.0
            slot = 1
            for f in range(nt):
                q = free[f]
                if q < s:
                    if kinds[q] == KIND_DEPTH:
                        row[f] = s_phi * V[q, d]
                    else:
                        row[f] = proj[slot * j + d]
                        slot += 1
                elif q == s:
                    row[f] = -dy / dur
                else:
                    row[f] = -dy * raw / dur if inside else 0.0
            for f in range(nt):
                rf = row[f]
                if rf != 0.0:
                    g[f] += rf * r
                    for e in range(f + 1):
                        A[f, e] += rf * row[e]
            if n_off > 0 and s_phi != 0.0:  # ∂y_d/∂offset_d = s(φ): one entry per residual
                fd = nt + d
                g[fd] += s_phi * r
                A[fd, fd] += s_phi * s_phi
                for f in range(nt):
                    A[fd, f] += s_phi * row[f]
    for f in range(nf):
        for e in range(f):
            A[e, f] = A[f, e]
    cost = data
    for f in range(nf):
        q = free[f]
        pw = prior_w[q]
        if pw > 0.0:
            r = pw * (prior_mu[q] - theta[q])
            cost += r * r
            A[f, f] += pw * pw
            g[f] += pw * r
    return 0, cost, data


@numba.njit(cache=True)
def fit(blob, coeffs, corr, kinds, base, centers, inv_sigma, times, frames, theta, free, lo, hi, prior_mu,
        prior_w, max_iterations, damping, stats) -> int:
    """Bounded Levenberg–Marquardt from θ (updated in place): at most ``max_iterations`` steps,
    each step projected into [lo, hi]. Writes cost, RMS residual (rad, data only), iterations and
    frames into ``stats``. Returns 0, or the status of a θ the model cannot evaluate."""
    j, k = coeffs.shape[1], coeffs.shape[2]
    s = kinds.shape[0]
    nf = free.shape[0]
    C, V, dC, w, dw, b, db = _scratch(coeffs, kinds)
    row = np.empty(nf)
    A = np.empty((nf, nf))
    g = np.empty(nf)
    A2 = np.empty((nf, nf))
    g2 = np.empty(nf)
    G = np.empty(((s + 1) * j, k))
    u = np.empty((s + 1) * j)
    du = np.empty(j)
    u0 = np.empty((s + 1) * j)
    u1 = np.empty((s + 1) * j)
    trial = theta.copy()
    status, cost, data = _linearize(blob, coeffs, corr, kinds, base, centers, inv_sigma, times, frames, theta,
                                    free, prior_mu, prior_w, C, V, dC, w, dw, b, db, G, u, du, u0, u1, row, A, g)
    if status != 0:
        return status
    mu = damping
    iterations = 0
    M = np.empty((nf, nf))
    while iterations < max_iterations:
        iterations += 1
        for f in range(nf):
            for e in range(nf):
                M[f, e] = A[f, e]
            M[f, f] += mu * A[f, f] + 1e-12
        step = np.linalg.solve(M, g)
        trial[:] = theta
        for f in range(nf):
            q = free[f]
            trial[q] = min(hi[q], max(lo[q], theta[q] + step[f]))
        st, cost2, data2 = _linearize(blob, coeffs, corr, kinds, base, centers, inv_sigma, times, frames, trial,
                                      free, prior_mu, prior_w, C, V, dC, w, dw, b, db, G, u, du, u0, u1, row, A2, g2)
        if st == 0 and cost2 < cost:
            gain = (cost - cost2) / max(cost, 1e-300)
            theta[:] = trial
            A[:, :] = A2
            g[:] = g2
            cost, data = cost2, data2
            mu = max(mu / 3.0, 1e-9)
            if gain < 1e-5:  # converged for this frame (the next frame refines further)
                break
        else:
            mu *= 4.0
            if mu > 1e6:
                break
    if nf == 0:
        iterations = 0
    stats[S_COST] = cost
    stats[S_RMS] = np.sqrt(data / max(1, times.shape[0] * j))
    stats[S_ITERATIONS] = iterations
    stats[S_FRAMES] = times.shape[0]
    return 0


@numba.njit(cache=True)
def costs(blob, coeffs, corr, kinds, base, centers, inv_sigma, times, frames, thetas, out) -> None:
    """Data cost Σ r² of each row of θ candidates (inf where the model cannot be evaluated)."""
    j = coeffs.shape[1]
    s = kinds.shape[0]
    C, V, dC, w, dw, b, db = _scratch(coeffs, kinds)
    y = np.empty(j)
    for r in range(thetas.shape[0]):
        theta = thetas[r]
        if blend(blob, coeffs, corr, kinds, theta[:s], C, V, dC, w, dw, False) != 0:
            out[r] = np.inf
            continue
        t0, dur = theta[s], theta[s + 1]
        total = 0.0
        for m in range(times.shape[0]):
            phi = min(1.0, max(0.0, (times[m] - t0) / dur))
            angles(C, V, kinds, base, theta, phi, centers, inv_sigma, b, db, y)
            for d in range(j):
                e = frames[m, d] - y[d]
                total += e * e
        out[r] = total
