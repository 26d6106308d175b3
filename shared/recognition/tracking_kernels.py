"""The compiled ``tracking`` filter: one frame of the forward filter over rest, other motion, the
after states and the tracks, for one stream. ``tests/reference_tracking.py`` states the same math
in plain Python; the tests hold the two equal. See docs/recognition.md ("The tracking model").

Everything the kernel reads and writes is in five flat arrays, so a call costs a few array
arguments (numba unboxes each one):

* ``fpar`` (float64) settings, ``ipar`` (int64) sizes and per-primitive / per-group records with
  offsets into ``ipar`` (index lists) and ``fdat`` (float64 data: templates, priors, postures);
* ``sf`` (float64) and ``si`` (int64) one stream's state, laid out by :func:`state_layout`.

A track record (``TREC + 2·PMAX + PMAX²`` floats) holds its primitive, onset time, log-rate
linearization point, log weight (everything not depending on θ), the scalar c of its quadratic,
its context level, then A (PMAX × PMAX), b and θ. The evidence about θ is −½ (c − 2bᵀθ + θᵀAθ).
"""

from __future__ import annotations

import math

import numba
import numpy as np

NEG = -1e300
LOG_2PI = math.log(2.0 * math.pi)
MEDIAN_ABS_TO_SIGMA = 0.6744897501960817 * math.sqrt(6.0)

# ---- fpar: settings
(F_GAIN, F_TRACK_MAX, F_CTX_GAIN, F_JITTER, F_LOG_FLOOR, F_OUT_FRAC, F_ONSET, F_RO, F_OR, F_AO,
 F_AFTER_SPEED, F_BEAM, F_LOG_EARLY, F_REST_HOLD, F_NOISE_FIXED, F_TOLERANCE, F_JOINT, F_REST, F_CTX_STEP,
 F_RATE_HOP, F_MIX_MIN, F_NOISE_TIME, F_NOISE_MAX_VAR, F_STILL_SPEED, F_STILL_SIGMAS, F_DELAY, F_SETTLE,
 F_RETURN_TIME, F_RATE_MARGIN, F_SIZE) = range(30)

# ---- ipar header
(I_B, I_K, I_G, I_PMAX, I_JMAX, I_CAP, I_SLOTS, I_SMAX, I_LEVELS, I_MMAX, I_MAXTRACKS, I_NCTX, I_LOG_OTHER,
 I_BIAS, I_PRIM_BASE, I_GROUP_BASE, I_HOLD_VAR, I_NOISE_GAIN, I_JOINTS, I_HEADER) = range(20)
# ---- per-primitive record in ipar
(PR_OWN, PR_J, PR_CTX, PR_CTX_LEN, PR_CTX_VAL, PR_GROUP, PR_K, PR_G, PR_TAB, PR_LAM, PR_GRID_N, PR_GRID_C,
 PR_GRID_A, PR_S, PR_RATE, PR_CTX_SET, PR_PEOPLE, PR_SIZE) = range(18)
# ---- per-group record in ipar
(GR_DOFS, GR_LEN, GR_VAL, GR_NPRIM, GR_HELD, GR_SIZE) = range(6)

# ---- sf scalars
(S_T_PREV, S_HAVE_PREV, S_NOISE_VAR, S_NOISE_INIT, S_HIST_N, S_OTHER, S_FRAMES, S_SCALARS) = range(8)
# ---- track record fields (then A, b, θ); T_LOGML caches the log marginal likelihood of its quadratic
(T_PRIM, T_T0, T_RHO, T_LOGW, T_C, T_LEVEL, T_LOGML, TREC) = range(8)
# ---- output columns per primitive (then the mixing parameters)
(O_PROB, O_LLR, O_DECISION, O_PHASE, O_DURATION, OUT_FIXED) = range(6)

_JIT = dict(cache=True, error_model="numpy")
_INLINE = dict(cache=True, error_model="numpy", inline="always")

@numba.njit(cache=True)
def track_size(pmax: int) -> int:
    return TREC + pmax * pmax + 2 * pmax


@numba.njit(cache=True)
def dof_stats_size(pmax: int) -> int:
    return pmax * pmax + pmax + 1


def state_layout(ipar: np.ndarray, joint: bool) -> dict[str, int]:
    """Offsets of the parts of ``sf`` (and its total size) for a packed model."""
    b, k, g, pmax, jmax, cap, slots = (int(ipar[i]) for i in (I_B, I_K, I_G, I_PMAX, I_JMAX, I_CAP, I_SLOTS))
    nctx, levels, mmax = int(ipar[I_NCTX]), int(ipar[I_LEVELS]), int(ipar[I_MMAX])
    out = {}
    pos = S_SCALARS
    for name, size in (("rest", g * slots), ("after", k), ("after_t", k), ("after_level", k),
                       ("after_pose", k * jmax), ("hist", 3 * b), ("ctx", nctx * levels * (2 + mmax)),
                       ("prev", b), ("returning", g),
                       ("scratch", jmax * pmax + 4 * jmax + 2 * pmax + 3 + mmax + jmax + 1 + pmax * pmax + pmax
                        + g * slots + g + 3 * k + cap + b),
                       ("tracks", cap * track_size(pmax)),
                       ("dofstats", cap * jmax * dof_stats_size(pmax) if not joint else 0)):
        out[name] = pos
        pos += size
    out["size"] = pos
    return out


# ------------------------------------------------------------------------------ small helpers
@numba.njit(**_INLINE)
def _lae(a: float, b: float) -> float:
    """log(e^a + e^b), with NEG as log 0."""
    if a <= NEG * 0.5:
        return b
    if b <= NEG * 0.5:
        return a
    if a > b:
        return a + math.log1p(math.exp(b - a))
    return b + math.log1p(math.exp(a - b))


@numba.njit(**_INLINE)
def _gauss(x: float, mu: float, var: float, log_other: float) -> float:
    d = x - mu
    return -0.5 * d * d / var - 0.5 * (LOG_2PI + math.log(var)) - log_other


@numba.njit(**_INLINE)
def _insert_top(top: np.ndarray, count: int, m: int, value: float) -> int:
    """Keep the m largest values seen in top[0:count] (descending); returns the new count."""
    if m == 0:
        return 0
    if count < m:
        i = count
        count += 1
    elif value > top[m - 1]:
        i = m - 1
    else:
        return count
    while i > 0 and top[i - 1] < value:
        top[i] = top[i - 1]
        i -= 1
    top[i] = value
    return count


@numba.njit(**_INLINE)
def _cholesky_logdet_solve(a: np.ndarray, ao: int, p: int, pmax: int, b: np.ndarray, bo: int,
                           l_buf: np.ndarray, x: np.ndarray) -> float:
    """Solve A x = b (A symmetric positive definite, stored p×p at a[ao], row stride pmax) into x;
    returns log det A (or NaN if A is not positive definite). L's diagonal is stored as its
    reciprocals, so the factorization and both solves divide only p times."""
    prod = 1.0
    logdet = 0.0
    for i in range(p):
        for j in range(i):
            s = a[ao + i * pmax + j]
            for q in range(j):
                s -= l_buf[i * pmax + q] * l_buf[j * pmax + q]
            l_buf[i * pmax + j] = s * l_buf[j * pmax + j]
        s = a[ao + i * pmax + i]
        for q in range(i):
            s -= l_buf[i * pmax + q] * l_buf[i * pmax + q]
        if s <= 0.0:
            return math.nan
        prod *= s
        if prod > 1e150 or prod < 1e-150:  # keep the running product of the pivots in range
            logdet += math.log(prod)
            prod = 1.0
        l_buf[i * pmax + i] = 1.0 / math.sqrt(s)
    logdet += math.log(prod)
    for i in range(p):  # L y = b
        s = b[bo + i]
        for q in range(i):
            s -= l_buf[i * pmax + q] * x[q]
        x[i] = s * l_buf[i * pmax + i]
    for i in range(p - 1, -1, -1):  # Lᵀ x = y
        s = x[i]
        for q in range(i + 1, p):
            s -= l_buf[q * pmax + i] * x[q]
        x[i] = s * l_buf[i * pmax + i]
    return logdet


@numba.njit(**_INLINE)
def _log_ml(a: np.ndarray, ao: int, b: np.ndarray, bo: int, c: float, p: int, pmax: int,
            l_buf: np.ndarray, x: np.ndarray) -> float:
    """−½ (c − bᵀA⁻¹b) − ½ log det A; x receives A⁻¹ b."""
    logdet = _cholesky_logdet_solve(a, ao, p, pmax, b, bo, l_buf, x)
    if logdet != logdet:
        return NEG
    quad = 0.0
    for i in range(p):
        quad += b[bo + i] * x[i]
    return -0.5 * (c - quad) - 0.5 * logdet


@numba.njit(**_INLINE)
def _held(ipar, fdat, d, nvar):
    """Variance of column d held at rest: its hold variance plus the joint noise it sees."""
    g = fdat[ipar[I_NOISE_GAIN] + d]
    return fdat[ipar[I_HOLD_VAR] + d] + g * g * nvar


@numba.njit(**_INLINE)
def _context_level(extra: float, step: float, levels: int) -> int:
    if extra < step / math.sqrt(2.0):
        return 0
    # The top level for anything at or past it, NaN and inf too: int() of those is garbage, an
    # index out of every buffer (a segfault) or an exponent that overflows in _context_extra.
    if not extra < step * 2.0 ** (levels - 2):
        return levels - 1
    lv = int(math.floor(math.log2(extra / step) + 0.5)) + 1
    return min(lv, levels - 1)


@numba.njit(**_INLINE)
def _context_extra(level: int, step: float) -> float:
    if level == 0:
        return 0.0
    return step * 2.0 ** (level - 1)


# ------------------------------------------------------------------------------ the frame
@numba.njit(**_JIT)
def _context(fpar, ipar, fdat, sf, lay_ctx, x, prim, level, nvar):
    """(Σ evidence, offset of its top-m excesses, their count) of a primitive's held DOFs at a
    context level, computed once per frame and context set (cached in sf)."""
    mmax = ipar[I_MMAX]
    levels = ipar[I_LEVELS]
    rec = ipar[I_PRIM_BASE] + prim * PR_SIZE
    cset = ipar[rec + PR_CTX_SET]
    base = lay_ctx + (cset * levels + level) * (2 + mmax)
    if sf[base] != 0.0:  # done this frame; sf[base] = 1 + count
        return sf[base + 1], base + 2, int(sf[base]) - 1
    log_other = ipar[I_LOG_OTHER]
    extra2 = _context_extra(level, fpar[F_CTX_STEP]) ** 2
    floor = fpar[F_LOG_FLOOR]
    n = ipar[rec + PR_CTX_LEN]
    off, voff = ipar[rec + PR_CTX], ipar[rec + PR_CTX_VAL]
    m = int(fpar[F_OUT_FRAC] * (ipar[rec + PR_J] + n)) if fpar[F_TOLERANCE] > 0.5 else 0
    m = min(m, mmax)
    total = 0.0
    count = 0
    top = sf[base + 2: base + 2 + mmax]
    for i in range(n):
        d = ipar[off + i]
        g = _gauss(x[d], fdat[voff + i], _held(ipar, fdat, d, nvar) + extra2, fdat[log_other + d])
        total += g
        if g < floor:
            count = _insert_top(top, count, m, floor - g)
    sf[base] = 1.0 + count
    sf[base + 1] = total
    return total, base + 2, count


@numba.njit(**_JIT)
def _group_evidence(fpar, ipar, fdat, sf, lay_prev, x, group, nvar, s, returning, top):
    """Σ evidence of a rest group's DOFs, the worst (within the budget) floored: at their posture
    (rest), or (``returning``) each offset from it the previous frame's shrunk by the fraction s."""
    grec = ipar[I_GROUP_BASE] + group * GR_SIZE
    n, off, voff = ipar[grec + GR_LEN], ipar[grec + GR_DOFS], ipar[grec + GR_VAL]
    log_other = ipar[I_LOG_OTHER]
    floor = fpar[F_LOG_FLOOR]
    tolerance = fpar[F_TOLERANCE] > 0.5
    m = min(int(fpar[F_OUT_FRAC] * n) if tolerance else 0, ipar[I_MMAX])
    total = 0.0
    count = 0
    for i in range(n):
        d = ipar[off + i]
        o = x[d] - fdat[voff + i]
        var = _held(ipar, fdat, d, nvar)
        mean = 0.0
        if returning:
            gn = fdat[ipar[I_NOISE_GAIN] + d]
            mean = s * (sf[lay_prev + d] - fdat[voff + i])
            var += s * s * gn * gn * nvar
            if tolerance:
                grow = min(fpar[F_GAIN] * abs(o), fpar[F_TRACK_MAX])
                var += grow * grow
        g = _gauss(o, mean, var, fdat[log_other + d])
        total += g
        if g < floor:
            count = _insert_top(top, count, m, floor - g)
    for i in range(count):
        total += top[i]
    return total


@numba.njit(**_JIT)
def _return_fraction(fpar, ipar, fdat, sf, lay_prev, x, group, dt):
    """The common fraction s ∈ [0, e^(−dt / return_time)] by which the group's offsets from their
    posture shrank since the previous frame (least squares)."""
    grec = ipar[I_GROUP_BASE] + group * GR_SIZE
    n, off, voff = ipar[grec + GR_LEN], ipar[grec + GR_DOFS], ipar[grec + GR_VAL]
    num, den = 0.0, 0.0
    for i in range(n):
        d = ipar[off + i]
        p = sf[lay_prev + d] - fdat[voff + i]
        num += p * (x[d] - fdat[voff + i])
        den += p * p
    if den <= 0.0:
        return 0.0
    return min(max(num / den, 0.0), math.exp(-dt / fpar[F_RETURN_TIME]))


@numba.njit(**_JIT)
def _log_still(fpar, ipar, sf, lay_prev, x, group, motion_var):
    """log P(the group's DOFs did not move since the previous frame), soft (see the reference)."""
    grec = ipar[I_GROUP_BASE] + group * GR_SIZE
    n, off = ipar[grec + GR_LEN], ipar[grec + GR_DOFS]
    c2 = fpar[F_STILL_SIGMAS] * fpar[F_STILL_SIGMAS]
    total = 0.0
    for i in range(n):
        d = ipar[off + i]
        v = x[d] - sf[lay_prev + d]
        excess = 0.5 * (v * v / motion_var - c2)
        if excess > 0.0:
            total -= excess
    return total


@numba.njit(**_JIT)
def _median(a):
    """Median of a (reordered in place), as numpy's: the mean of the two middle values when even."""
    n = a.shape[0]
    half = n // 2
    _select(a, half)
    hi = a[half]
    if n % 2 == 1:
        return hi
    lo = a[0]
    for i in range(1, half):
        if a[i] > lo:
            lo = a[i]
    return 0.5 * (lo + hi)


@numba.njit(**_JIT)
def _select(a, kth):
    """Partial sort: a[kth] becomes the kth smallest, smaller ones before it (Hoare quickselect)."""
    left, right = 0, a.shape[0] - 1
    while left < right:
        pivot = a[(left + right) // 2]
        i, j = left, right
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if kth <= j:
            right = j
        elif kth >= i:
            left = i
        else:
            return


@numba.njit(**_JIT)
def _noise(fpar, ipar, sf, lay, x, dt, scratch):
    """Joint-noise variance: fixed, or the running median-of-second-differences estimate."""
    if fpar[F_TOLERANCE] < 0.5:
        return 0.0
    if fpar[F_NOISE_FIXED] >= 0.0:
        return fpar[F_NOISE_FIXED]
    b = ipar[I_JOINTS]
    if b == 0:
        return 0.0  # no joint column to estimate it from (a vocabulary seen only through features)
    h = lay[5]
    n = int(sf[S_HIST_N])
    # shift the 3-frame history and append x
    for d in range(b):
        sf[h + d] = sf[h + b + d]
        sf[h + b + d] = sf[h + 2 * b + d]
        sf[h + 2 * b + d] = x[d]
    n = min(n + 1, 3)
    sf[S_HIST_N] = n
    if n == 3:
        diff = scratch[:b]
        for d in range(b):
            diff[d] = abs(sf[h + 2 * b + d] - 2.0 * sf[h + b + d] + sf[h + d])
        med = _median(diff)
        v = (med / MEDIAN_ABS_TO_SIGMA) ** 2
        if sf[S_NOISE_INIT] < 0.5:
            sf[S_NOISE_VAR] = v
            sf[S_NOISE_INIT] = 1.0
        else:
            sf[S_NOISE_VAR] += min(1.0, dt / fpar[F_NOISE_TIME]) * (v - sf[S_NOISE_VAR])
    return min(sf[S_NOISE_VAR], fpar[F_NOISE_MAX_VAR])


@numba.njit(**_JIT)
def _template_row(fdat, tab, g_points, j, width, phi, jd, out):
    """Channels of DOF jd at phase phi (linear between grid points; constant, not moving, beyond)."""
    k = (width - 3) // 2
    if phi <= 0.0 or phi >= 1.0:
        row = tab + ((0 if phi <= 0.0 else g_points - 1) * j + jd) * width
        for c in range(width):
            out[c] = fdat[row + c]
        for c in range(k + 1, 2 * k + 2):
            out[c] = 0.0
        return
    pos = phi * (g_points - 1)
    i = min(int(math.floor(pos)), g_points - 2)
    f = pos - i
    r0 = tab + (i * j + jd) * width
    r1 = r0 + j * width
    for c in range(width):
        out[c] = (1.0 - f) * fdat[r0 + c] + f * fdat[r1 + c]


@numba.njit(**_INLINE)
def _track_total(sf, tr):
    """log weight of a track: its θ-free part plus the (cached) log marginal likelihood."""
    return sf[tr + T_LOGW] + sf[tr + T_LOGML]


@numba.njit(**_JIT)
def _update_track(fpar, ipar, fdat, sf, lay, tr, dofstats, x, t, nvar, scratch_j, scratch_r,
                  scratch_w, scratch_g, scratch_n, scratch_row, top, l_buf, xbuf):
    """Score the frame under one track: regression update of its quadratic (own DOFs), its held
    DOFs at its context level, outliers within the budget."""
    pmax = ipar[I_PMAX]
    mmax = ipar[I_MMAX]
    jmax = ipar[I_JMAX]
    prim = int(sf[tr + T_PRIM])
    rec = ipar[I_PRIM_BASE] + prim * PR_SIZE
    k, j, g_points, tab = ipar[rec + PR_K], ipar[rec + PR_J], ipar[rec + PR_G], ipar[rec + PR_TAB]
    own = ipar[rec + PR_OWN]
    people = ipar[rec + PR_PEOPLE] == 1
    p = k + 1
    width = 2 * k + 3
    joint = fpar[F_JOINT] > 0.5
    tolerance = fpar[F_TOLERANCE] > 0.5
    floor = fpar[F_LOG_FLOOR]
    log_other = ipar[I_LOG_OTHER]
    rate = math.exp(sf[tr + T_RHO])
    phi = (t - sf[tr + T_T0] - fpar[F_DELAY]) * rate  # where the body is on the plan
    theta = tr + TREC + pmax * pmax + pmax
    moved_sq = 0.0
    # the phase grid rows around phi (constant, not moving, beyond the ends)
    if phi <= 0.0 or phi >= 1.0:
        r0 = tab + (0 if phi <= 0.0 else g_points - 1) * j * width
        r1 = r0
        f = 0.0
        moving = 0.0
    else:
        pos = phi * (g_points - 1)
        i0 = min(int(math.floor(pos)), g_points - 2)
        f = pos - i0
        r0 = tab + i0 * j * width
        r1 = r0 + j * width
        moving = 1.0
    f0 = 1.0 - f
    for jd in range(j):
        a0 = r0 + jd * width
        a1 = r1 + jd * width
        mu = f0 * fdat[a0] + f * fdat[a1]
        dmu = (f0 * fdat[a0 + k + 1] + f * fdat[a1 + k + 1]) * moving
        resid = f0 * fdat[a0 + 2 * k + 2] + f * fdat[a1 + 2 * k + 2]
        q_hat = mu
        speed = dmu
        for c in range(k):
            th = sf[theta + c]
            bc = f0 * fdat[a0 + 1 + c] + f * fdat[a1 + 1 + c]
            q_hat += bc * th
            speed += (f0 * fdat[a0 + k + 2 + c] + f * fdat[a1 + k + 2 + c]) * moving * th
            scratch_j[c * jmax + jd] = bc  # column-major: one regressor's values over the DOFs
        scratch_j[k * jmax + jd] = phi * speed
        start = fdat[tab + jd * width]
        moved = q_hat - start
        moved_sq += moved * moved
        d = ipar[own + jd]
        if people:  # the data's own tolerance (in resid), and the joint noise as it reaches the feature
            gn = fdat[ipar[I_NOISE_GAIN] + d]
            var = resid + gn * gn * nvar
        else:
            var = _held(ipar, fdat, d, nvar)
            if tolerance:
                grow = min(fpar[F_GAIN] * abs(moved), fpar[F_TRACK_MAX])
                jit = fpar[F_JITTER] * rate * speed
                var += grow * grow + jit * jit + resid
        r = x[d] - mu
        e = r
        for c in range(p):
            e -= scratch_j[c * jmax + jd] * sf[theta + c]
        scratch_r[jd] = r
        scratch_w[jd] = 1.0 / var
        norm = -0.5 * (LOG_2PI + math.log(var)) - fdat[log_other + d]  # log N's constant − log p_other
        scratch_g[jd] = -0.5 * e * e / var + norm
        scratch_n[jd] = norm
    extra = fpar[F_CTX_GAIN] * math.sqrt(moved_sq / max(j, 1)) if tolerance and not people else 0.0
    level = _context_level(extra, fpar[F_CTX_STEP], ipar[I_LEVELS])
    sf[tr + T_LEVEL] = level
    ctx_total, ctx_top, ctx_count = _context(fpar, ipar, fdat, sf, lay[6], x, prim, level, nvar)
    # Outliers: the largest excesses below the floor among own DOFs and held DOFs, within the budget.
    m = min(int(fpar[F_OUT_FRAC] * (j + ipar[rec + PR_CTX_LEN])) if tolerance else 0, mmax)
    count = 0
    for i in range(ctx_count):
        count = _insert_top(top, count, m, sf[ctx_top + i])
    for jd in range(j):
        if scratch_g[jd] < floor:
            count = _insert_top(top, count, m, floor - scratch_g[jd])
    threshold = top[count - 1] if count == m and m > 0 else math.inf
    if count < m:
        threshold = 0.0  # every DOF below the floor fits in the budget
    logw = sf[tr + T_LOGW] + ctx_total
    # held DOFs among the outliers: their excesses are in the budget if at or above the threshold
    for i in range(ctx_count):
        if m > 0 and sf[ctx_top + i] >= threshold:
            logw += sf[ctx_top + i]
    a_off = tr + TREC
    b_off = a_off + pmax * pmax
    ds = dof_stats_size(pmax)
    # outliers leave the regression (weight 0) and cost the floor; the others add their normalizer
    cw = 0.0
    for jd in range(j):
        g = scratch_g[jd]
        if m > 0 and g < floor and floor - g >= threshold:
            logw += floor
            scratch_w[jd] = 0.0
        else:
            logw += scratch_n[jd]
            cw += scratch_w[jd] * scratch_r[jd] * scratch_r[jd]
            scratch_r[jd] *= scratch_w[jd]  # from here on: w r
    sf[tr + T_LOGW] = logw
    sf[tr + T_C] += cw
    for a in range(p):  # A += Jᵀ W J (both triangles), b += Jᵀ W r: dot products over the DOFs
        ca = a * jmax
        sb = 0.0
        for jd in range(j):
            sb += scratch_j[ca + jd] * scratch_r[jd]
        sf[b_off + a] += sb
        for b in range(a + 1):
            cb = b * jmax
            sa = 0.0
            for jd in range(j):
                sa += scratch_j[ca + jd] * scratch_w[jd] * scratch_j[cb + jd]
            sf[a_off + a * pmax + b] += sa
            if b != a:
                sf[a_off + b * pmax + a] += sa
    if not joint:
        for jd in range(j):
            w = scratch_w[jd]
            if w == 0.0:
                continue
            o = dofstats + jd * ds
            wr = scratch_r[jd]
            for a in range(p):
                ja = scratch_j[a * jmax + jd]
                for b in range(p):
                    sf[o + a * pmax + b] += w * ja * scratch_j[b * jmax + jd]
                sf[o + pmax * pmax + a] += ja * wr
            sf[o + pmax * pmax + pmax] += wr * wr / w
    # one Cholesky per frame: the new estimate θ and the log marginal likelihood
    logml = _log_ml(sf, a_off, sf, b_off, sf[tr + T_C], p, pmax, l_buf, xbuf)
    if logml > NEG * 0.5:
        for c in range(p):
            sf[theta + c] = xbuf[c]
    if not joint:
        logml = 0.0
        for jd in range(j):
            o = dofstats + jd * ds
            logml += _log_ml(sf, o, sf, o + pmax * pmax, sf[o + pmax * pmax + pmax], p, pmax, l_buf, xbuf)
    sf[tr + T_LOGML] = logml


@numba.njit(**_JIT)
def _new_track(ipar, fdat, sf, tr, dofstats, prim, t, logw, joint):
    """A track starting at t: the prior as its quadratic, θ at the prior mean."""
    pmax = ipar[I_PMAX]
    rec = ipar[I_PRIM_BASE] + prim * PR_SIZE
    k, lam, rate = ipar[rec + PR_K], ipar[rec + PR_LAM], ipar[rec + PR_RATE]
    p = k + 1
    for i in range(track_size(pmax)):
        sf[tr + i] = 0.0
    sf[tr + T_PRIM] = prim
    sf[tr + T_T0] = t
    sf[tr + T_RHO] = 0.5 * (fdat[rate] + fdat[rate + 1])
    half_logdet = 0.0
    a_off = tr + TREC
    for i in range(p):
        sf[a_off + i * pmax + i] = fdat[lam + i]
        half_logdet += 0.5 * math.log(fdat[lam + i])
    sf[tr + T_LOGW] = logw + half_logdet
    if not joint:
        j = ipar[rec + PR_J]
        ds = dof_stats_size(pmax)
        for jd in range(j):
            o = dofstats + jd * ds
            for i in range(ds):
                sf[o + i] = 0.0
            for i in range(p):
                sf[o + i * pmax + i] = fdat[lam + i]
        sf[tr + T_LOGW] += half_logdet * (j - 1)


@numba.njit(**_JIT)
def _remove_track(sf, si, lay_tracks, lay_dof, idx, tsize, dsize):
    """Drop track idx by moving the last one into its place."""
    last = si[0] - 1
    if idx != last:
        a, b = lay_tracks + idx * tsize, lay_tracks + last * tsize
        for i in range(tsize):
            sf[a + i] = sf[b + i]
        if dsize > 0:
            a, b = lay_dof + idx * dsize, lay_dof + last * dsize
            for i in range(dsize):
                sf[a + i] = sf[b + i]
    si[0] = last


@numba.njit(**_JIT)
def step(fpar, ipar, fdat, sf, si, lay, x, t, out):
    """One frame x (B,) at time t (s) of one stream; writes out (k, OUT_FIXED + SMAX).
    Returns 0; or, changing nothing: −1 when t is earlier than the previous frame (or not finite),
    −2 when x has the wrong length, −3 − d when x[d] is not finite."""
    b_dofs, k, ng, pmax, jmax = ipar[I_B], ipar[I_K], ipar[I_G], ipar[I_PMAX], ipar[I_JMAX]
    cap, slots, smax, levels, mmax = ipar[I_CAP], ipar[I_SLOTS], ipar[I_SMAX], ipar[I_LEVELS], ipar[I_MMAX]
    joint = fpar[F_JOINT] > 0.5
    lay_rest, lay_after, lay_after_t, lay_after_lv, lay_pose, lay_hist, lay_ctx, lay_tracks, lay_dof, lay_prev = (
        lay[0], lay[1], lay[2], lay[3], lay[4], lay[5], lay[6], lay[7], lay[8], lay[9])
    lay_ret = lay[10]
    tsize = track_size(pmax)
    dsize = 0 if joint else jmax * dof_stats_size(pmax)
    if x.shape[0] != b_dofs:
        return -2
    for d in range(b_dofs):
        if not math.isfinite(x[d]):
            return -3 - d
    if not math.isfinite(t) or (sf[S_HAVE_PREV] > 0.5 and t < sf[S_T_PREV]):
        return -1
    had_prev = sf[S_HAVE_PREV] > 0.5
    dt = t - sf[S_T_PREV] if had_prev else 0.0
    sf[S_T_PREV] = t
    sf[S_HAVE_PREV] = 1.0
    sf[S_FRAMES] += 1.0
    # scratch: views of one part of the state, so a frame allocates nothing
    base = lay[11]
    scratch_j = sf[base: base + jmax * pmax]
    base += jmax * pmax
    scratch_r = sf[base: base + jmax]
    scratch_w = sf[base + jmax: base + 2 * jmax]
    scratch_g = sf[base + 2 * jmax: base + 3 * jmax]
    scratch_n = sf[base + 3 * jmax: base + 4 * jmax]
    base += 4 * jmax
    scratch_row = sf[base: base + 2 * pmax + 3]
    base += 2 * pmax + 3
    top = sf[base: base + mmax + jmax + 1]
    base += mmax + jmax + 1
    l_buf = sf[base: base + pmax * pmax]
    base += pmax * pmax
    xbuf = sf[base: base + pmax]
    base += pmax
    prev_rest = sf[base: base + ng * slots]
    base += ng * slots
    prev_ret = sf[base: base + ng]
    base += ng
    prev_after = sf[base: base + k]
    mass = sf[base + k: base + 2 * k]
    best_f = sf[base + 2 * k: base + 3 * k]
    base += 3 * k
    totals = sf[base: base + cap]
    base += cap
    nvar = _noise(fpar, ipar, sf, lay, x, dt, sf[base: base + b_dofs])
    for i in range(ipar[I_NCTX] * levels):
        sf[lay_ctx + i * (2 + mmax)] = 0.0
    # ---- transition probabilities over dt (continuous time)
    r_rest = fpar[F_ONSET] + fpar[F_RO]
    leave_rest = -math.expm1(-r_rest * dt)
    p_on = fpar[F_ONSET] / r_rest * leave_rest  # rest → a movement of its group
    p_ro = fpar[F_RO] / r_rest * leave_rest  # rest → other
    r_ret = fpar[F_SETTLE] + fpar[F_RO]
    leave_ret = -math.expm1(-r_ret * dt)
    p_settle = fpar[F_SETTLE] / r_ret * leave_ret  # returning → rest
    p_reto = fpar[F_RO] / r_ret * leave_ret  # returning → other
    p_or = -math.expm1(-fpar[F_OR] * dt)  # other → returning
    p_ao = -math.expm1(-fpar[F_AO] * dt)  # after → returning
    moving = dt > 0.0
    # ---- rest slots, returning, other, after (from the previous frame's normalized weights)
    prev_other = sf[S_OTHER]
    other = prev_other - fpar[F_OR] * dt if moving else prev_other
    held_frames = 0
    if moving:
        held_frames = min(max(int(math.ceil(fpar[F_REST_HOLD] / dt - 1e-9)), 0), slots - 1)
    for i in range(ng * slots):
        prev_rest[i] = sf[lay_rest + i]
    for gi in range(ng):
        prev_ret[gi] = sf[lay_ret + gi]
    for i in range(k):
        prev_after[i] = sf[lay_after + i]
    lp_ro = math.log(p_ro) if p_ro > 0.0 else NEG
    lp_reto = math.log(p_reto) if p_reto > 0.0 else NEG
    lp_settle = math.log(p_settle) if p_settle > 0.0 else NEG
    lp_ao = math.log(p_ao) if p_ao > 0.0 else NEG
    for gi in range(ng):
        if not moving:
            continue
        group_held = ipar[ipar[I_GROUP_BASE] + gi * GR_SIZE + GR_HELD] == 1
        held_here = held_frames if group_held else 0  # people do not hold still first
        total = NEG
        for i in range(slots):
            total = _lae(total, prev_rest[gi * slots + i])
        other = _lae(other, total + lp_ro)
        other = _lae(other, prev_ret[gi] + lp_reto)
        # a still frame ages every rest slot by a frame (held from held_frames on); motion
        # sends the rest back to its first slot
        still = 0.0
        if had_prev and group_held:
            still = _log_still(fpar, ipar, sf, lay_prev, x, gi, (fpar[F_STILL_SPEED] * dt) ** 2 + 2.0 * nvar)
        moved = math.log(-math.expm1(still)) if still < 0.0 else NEG
        for i in range(slots):
            sf[lay_rest + gi * slots + i] = NEG
        first = lay_rest + gi * slots + (slots - 1 if held_here == 0 else 0)
        for i in range(slots):
            w = prev_rest[gi * slots + i]
            if w <= NEG * 0.5:
                continue
            age = min(i + 1, slots - 1)
            if age >= held_here:
                age = slots - 1
            o = lay_rest + gi * slots + age
            sf[o] = _lae(sf[o], w - r_rest * dt + still)
            if moved > NEG * 0.5:
                sf[first] = _lae(sf[first], w - r_rest * dt + moved)
        sf[first] = _lae(sf[first], prev_ret[gi] + lp_settle)
        ret = _lae(prev_ret[gi] - r_ret * dt if prev_ret[gi] > NEG * 0.5 else NEG,
                   prev_other + (math.log(p_or / ng) if p_or > 0.0 else NEG))
        for i in range(k):
            if ipar[ipar[I_PRIM_BASE] + i * PR_SIZE + PR_GROUP] == gi:
                ret = _lae(ret, prev_after[i] + lp_ao)
        sf[lay_ret + gi] = ret
    for i in range(k):
        if prev_after[i] > NEG * 0.5 and moving:
            sf[lay_after + i] = prev_after[i] - fpar[F_AO] * dt
    # ---- tracks past their end hand their weight to their primitive's after state
    idx = 0
    while idx < si[0]:
        tr = lay_tracks + idx * tsize
        prim = int(sf[tr + T_PRIM])
        rec = ipar[I_PRIM_BASE] + prim * PR_SIZE
        kc = ipar[rec + PR_K]
        theta = tr + TREC + pmax * pmax + pmax
        rho_hat = sf[tr + T_RHO] + sf[theta + kc]
        rate_off = ipar[rec + PR_RATE]
        if rho_hat < fdat[rate_off] - fpar[F_RATE_MARGIN] or rho_hat > fdat[rate_off + 1] + fpar[F_RATE_MARGIN]:
            _remove_track(sf, si, lay_tracks, lay_dof, idx, tsize, dsize)  # a duration far outside the primitive's
            continue
        # a movement lasts until the first frame at or past its end (the controller's 'finished')
        if (t - sf[tr + T_T0] - dt) * math.exp(rho_hat) >= 1.0 + 1e-9:
            w = _track_total(sf, tr)
            a = sf[lay_after + prim]
            if a <= NEG * 0.5 or w > a:
                j, tab, g_points = ipar[rec + PR_J], ipar[rec + PR_TAB], ipar[rec + PR_G]
                width = 2 * kc + 3
                for jd in range(j):
                    row = tab + ((g_points - 1) * j + jd) * width
                    v = fdat[row]
                    for c in range(kc):
                        v += fdat[row + 1 + c] * sf[theta + c]
                    sf[lay_pose + prim * jmax + jd] = v
                sf[lay_after_t + prim] = sf[tr + T_T0] + math.exp(-rho_hat)
                sf[lay_after_lv + prim] = sf[tr + T_LEVEL]
            sf[lay_after + prim] = _lae(a, w)
            _remove_track(sf, si, lay_tracks, lay_dof, idx, tsize, dsize)
        else:
            idx += 1
    # ---- spawn one track per primitive (from held rest; from anywhere with rest off)
    if moving:
        log_early = fpar[F_LOG_EARLY]
        for prim in range(k):
            rec = ipar[I_PRIM_BASE] + prim * PR_SIZE
            gi = ipar[rec + PR_GROUP]
            grec = ipar[I_GROUP_BASE] + gi * GR_SIZE
            if fpar[F_REST] > 0.5:
                src = prev_rest[gi * slots + slots - 1]
                early = NEG
                for i in range(slots - 1):
                    early = _lae(early, prev_rest[gi * slots + i])
                if early > NEG * 0.5 and log_early > NEG * 0.5:
                    src = _lae(src, early + log_early)
            else:
                src = prev_other
                for i in range(ng * slots):
                    src = _lae(src, prev_rest[i])
                for i in range(ng):
                    src = _lae(src, prev_ret[i])
                for i in range(k):
                    src = _lae(src, prev_after[i])
            if src <= NEG * 0.5 or p_on <= 0.0:
                continue
            logw = src + math.log(p_on / ipar[grec + GR_NPRIM])
            if logw <= -fpar[F_BEAM]:
                continue
            if si[0] >= cap:
                continue
            slot = si[0]
            si[0] += 1
            _new_track(ipar, fdat, sf, lay_tracks + slot * tsize, lay_dof + slot * dsize, prim, t, logw, joint)
    # ---- emissions
    z = NEG
    for gi in range(ng):
        e = _group_evidence(fpar, ipar, fdat, sf, lay_prev, x, gi, nvar, 0.0, False, top)
        for i in range(slots):
            o = lay_rest + gi * slots + i
            if sf[o] > NEG * 0.5:
                sf[o] += e
                z = _lae(z, sf[o])
        if sf[lay_ret + gi] > NEG * 0.5:
            s_ret = _return_fraction(fpar, ipar, fdat, sf, lay_prev, x, gi, dt) if had_prev else 0.0
            sf[lay_ret + gi] += _group_evidence(fpar, ipar, fdat, sf, lay_prev, x, gi, nvar, s_ret, had_prev, top)
            z = _lae(z, sf[lay_ret + gi])
    z = _lae(z, other)
    log_other = ipar[I_LOG_OTHER]
    floor = fpar[F_LOG_FLOOR]
    for prim in range(k):
        a = sf[lay_after + prim]
        if a <= NEG * 0.5:
            continue
        rec = ipar[I_PRIM_BASE] + prim * PR_SIZE
        j, own = ipar[rec + PR_J], ipar[rec + PR_OWN]
        spread = fpar[F_AFTER_SPEED] * max(t - sf[lay_after_t + prim], 0.0)
        ctx_total, ctx_top, ctx_count = _context(fpar, ipar, fdat, sf, lay_ctx, x, prim,
                                                 int(sf[lay_after_lv + prim]), nvar)
        m = min(int(fpar[F_OUT_FRAC] * (j + ipar[rec + PR_CTX_LEN])) if fpar[F_TOLERANCE] > 0.5 else 0, mmax)
        count = 0
        for i in range(ctx_count):
            count = _insert_top(top, count, m, sf[ctx_top + i])
        total = ctx_total
        for jd in range(j):
            d = ipar[own + jd]
            gn = fdat[ipar[I_NOISE_GAIN] + d] * spread
            g = _gauss(x[d], sf[lay_pose + prim * jmax + jd], _held(ipar, fdat, d, nvar) + gn * gn,
                       fdat[log_other + d])
            total += g
            if g < floor:
                count = _insert_top(top, count, m, floor - g)
        for i in range(count):
            total += top[i]
        sf[lay_after + prim] = a + total
        z = _lae(z, sf[lay_after + prim])
    for idx in range(si[0]):
        tr = lay_tracks + idx * tsize
        _update_track(fpar, ipar, fdat, sf, lay, tr, lay_dof + idx * dsize, x, t, nvar, scratch_j,
                      scratch_r, scratch_w, scratch_g, scratch_n, scratch_row, top, l_buf, xbuf)
        totals[idx] = _track_total(sf, tr)
        z = _lae(z, totals[idx])
    # ---- normalize
    for i in range(ng * slots):
        o = lay_rest + i
        if sf[o] > NEG * 0.5:
            sf[o] -= z
    for gi in range(ng):
        if sf[lay_ret + gi] > NEG * 0.5:
            sf[lay_ret + gi] -= z
    sf[S_OTHER] = other - z
    for prim in range(k):
        if sf[lay_after + prim] > NEG * 0.5:
            sf[lay_after + prim] -= z
    for idx in range(si[0]):
        sf[lay_tracks + idx * tsize + T_LOGW] -= z
        totals[idx] -= z
    # ---- prune: below the beam, then the least probable beyond max_tracks
    beam = fpar[F_BEAM]
    idx = 0
    n = si[0]
    while idx < si[0]:
        if totals[idx] <= -beam:
            last = si[0] - 1
            totals[idx] = totals[last]
            _remove_track(sf, si, lay_tracks, lay_dof, idx, tsize, dsize)
        else:
            idx += 1
    maxt = ipar[I_MAXTRACKS]
    while si[0] > maxt:
        worst = 0
        for idx in range(1, si[0]):
            if totals[idx] < totals[worst]:
                worst = idx
        last = si[0] - 1
        totals[worst] = totals[last]
        _remove_track(sf, si, lay_tracks, lay_dof, worst, tsize, dsize)
    # ---- move the rate linearization points
    hop = fpar[F_RATE_HOP]
    for idx in range(si[0]):
        tr = lay_tracks + idx * tsize
        prim = int(sf[tr + T_PRIM])
        kc = ipar[ipar[I_PRIM_BASE] + prim * PR_SIZE + PR_K]
        theta = tr + TREC + pmax * pmax + pmax
        delta = sf[theta + kc]
        if abs(delta) > hop:
            sf[tr + T_RHO] += delta
            _shift(sf, tr + TREC, tr + TREC + pmax * pmax, tr + T_C, kc + 1, pmax, kc, delta)
            sf[theta + kc] -= delta
            if not joint:
                j = ipar[ipar[I_PRIM_BASE] + prim * PR_SIZE + PR_J]
                ds = dof_stats_size(pmax)
                for jd in range(j):
                    o = lay_dof + idx * dsize + jd * ds
                    _shift(sf, o, o + pmax * pmax, o + pmax * pmax + pmax, kc + 1, pmax, kc, delta)
    for d in range(b_dofs):
        sf[lay_prev + d] = x[d]
    _outputs(fpar, ipar, fdat, sf, si, lay, t, totals, mass, best_f, out)
    return 0


@numba.njit(**_INLINE)
def _shift(sf, a_off, b_off, c_off, p, pmax, axis, delta):
    """Re-express −½ (c − 2bᵀθ + θᵀAθ) for a linearization point moved by delta along one axis:
    c ← c − 2 b_axis δ + A_axis,axis δ², b ← b − A[:, axis] δ."""
    b_axis = sf[b_off + axis]
    sf[c_off] += -2.0 * b_axis * delta + sf[a_off + axis * pmax + axis] * delta * delta
    for i in range(p):
        sf[b_off + i] -= sf[a_off + i * pmax + axis] * delta


@numba.njit(**_JIT)
def _outputs(fpar, ipar, fdat, sf, si, lay, t, totals, mass, best, out):
    k, ng, slots, pmax, smax = ipar[I_K], ipar[I_G], ipar[I_SLOTS], ipar[I_PMAX], ipar[I_SMAX]
    tsize = track_size(pmax)
    lay_rest, lay_after, lay_tracks, lay_ret = lay[0], lay[1], lay[7], lay[10]
    none = sf[S_OTHER]
    for i in range(ng * slots):
        none = _lae(none, sf[lay_rest + i])
    for i in range(ng):
        none = _lae(none, sf[lay_ret + i])
    for i in range(k):
        none = _lae(none, sf[lay_after + i])
    for i in range(k):
        mass[i] = NEG
        best[i] = -1.0
    for idx in range(si[0]):
        prim = int(sf[lay_tracks + idx * tsize + T_PRIM])
        mass[prim] = _lae(mass[prim], totals[idx])
        if best[prim] < 0 or totals[idx] > totals[int(best[prim])]:
            best[prim] = idx
    bias = ipar[I_BIAS]
    top, top_score = -1, NEG
    for i in range(k):
        if mass[i] > NEG * 0.5:
            score = mass[i] + fdat[bias + i]
            if top < 0 or score > top_score:
                top, top_score = i, score
    for i in range(k):
        row = i * (OUT_FIXED + smax)
        prob = math.exp(mass[i]) if mass[i] > NEG * 0.5 else 0.0
        rest_of = none
        for q in range(k):
            if q != i:
                rest_of = _lae(rest_of, mass[q])
        out[row + O_PROB] = prob
        out[row + O_LLR] = max(mass[i], -745.0) - rest_of
        out[row + O_DECISION] = 1.0 if (i == top and top_score > none) else 0.0
        out[row + O_PHASE] = 0.0
        out[row + O_DURATION] = math.nan
        for c in range(smax):
            out[row + OUT_FIXED + c] = math.nan
        if best[i] < 0:
            continue
        tr = lay_tracks + int(best[i]) * tsize
        rec = ipar[I_PRIM_BASE] + i * PR_SIZE
        kc = ipar[rec + PR_K]
        theta = tr + TREC + pmax * pmax + pmax
        rho_hat = sf[tr + T_RHO] + sf[theta + kc]
        out[row + O_PHASE] = min(max((t - sf[tr + T_T0]) * math.exp(rho_hat), 0.0), 1.0)
        if prob >= fpar[F_MIX_MIN]:
            out[row + O_DURATION] = math.exp(-rho_hat)
            n, gc, ga, s = ipar[rec + PR_GRID_N], ipar[rec + PR_GRID_C], ipar[rec + PR_GRID_A], ipar[rec + PR_S]
            nearest, nearest_d = 0, math.inf
            for gidx in range(n):
                d2 = 0.0
                for c in range(kc):
                    diff = fdat[gc + gidx * kc + c] - sf[theta + c]
                    d2 += diff * diff
                if d2 < nearest_d:
                    nearest, nearest_d = gidx, d2
            for c in range(s):
                out[row + OUT_FIXED + c] = fdat[ga + nearest * s + c]


@numba.njit(**_JIT)
def run(fpar, ipar, fdat, sf, si, lay, frames, times, out, counts):
    """Frames (T, B) at times (T,) through step(); out (T, k·(OUT_FIXED + SMAX)), counts (T,) tracks.
    Returns the index of the first frame whose time goes back, or −1."""
    for i in range(frames.shape[0]):
        if step(fpar, ipar, fdat, sf, si, lay, frames[i], times[i], out[i]) != 0:
            return i
        counts[i] = si[0]
    return -1
