"""The compiled §V classifier: per-frame features, the chain rule over a window, the phase.

One code path serves both APIs: :func:`push_frame` adds one frame to a stream's ring buffer and
evaluates the window ending at it; :func:`push_frames` loops it over a recording inside numba.

Chain-rule order (documented in docs/recognition.md): frames oldest → newest, and within a
frame the DOFs in the primitive's order, so variable (i, d) is conditioned on

* the same-time variables (i, d' < d): the time bins where each of their values occurs;
* every variable of the earlier frames i' < i: [q_min, 1] from the first bin where its value
  occurs (the intersection of those suffixes is the suffix of their largest q_min);

the conditioning sets are intersected; an empty intersection gives the uniform over [−2π, 2π].

Ring-buffer state (per stream, owned by StreamState):

* ``rset`` uint64 (n + 1, j + 1, W): per slot the prefix intersections A_d = ∩_{d' < d} T_d'
  (A_0 = all bins, A_j = all DOFs); slot n is scratch for the newest frame's T_d.
* ``rf`` float64 (n + 1, 4j + 6): per slot the clamped cell coordinates of x − ε and x + ε,
  log P(x | A_d) (no earlier-time constraint), first bin of A_d, and q = max_d first(T_d);
  row n holds [next slot, frames seen, log-likelihood ratio, probability, phase, window size].
"""

from __future__ import annotations

import math

import numba
import numpy as np

from shared.recognition.bits import (
    ONES,
    ZERO,
    U1,
    first_bit,
    is_empty,
    median_bit,
    next_clear,
    next_set,
    popcount_set,
    suffix_into,
)
from shared.recognition.tables import (
    P_B,
    P_C,
    P_EPS,
    P_INV_W,
    P_J,
    P_LO,
    P_LOG_FLOOR,
    P_LOG_UNIFORM,
    P_PER_BIN,
    P_SPAN,
    P_W,
)

# Row-n fields of rf.
M_HEAD, M_COUNT, M_LLR, M_PROB, M_PHASE, M_WINDOW = 0, 1, 2, 3, 4, 5

_SIG_PUSH = "int64(float64[::1], int32[:, :, ::1], uint64[:, :, :, ::1], uint64[:, :, ::1], float64[:, ::1], float64[::1])"
_SIG_BATCH = (
    "int64(float64[::1], int32[:, :, ::1], uint64[:, :, :, ::1], uint64[:, :, ::1], float64[:, ::1],"
    " float64[:, ::1], float64[:, ::1])"
)


@numba.njit(cache=True)
def time_set_into(par, bits, d, ulo, uhi, out):
    """out = bins where DOF d has histogram mass in the clamped cell range (ulo, uhi)."""
    cells = int(par[P_C])
    span = int(par[P_SPAN])
    for w in range(out.shape[0]):
        out[w] = ZERO
    if uhi <= ulo:
        return
    c0 = int(math.floor(ulo))
    c1 = int(math.ceil(uhi)) - 1
    if c1 > cells - 1:
        c1 = cells - 1
    while c0 <= c1:
        if c1 - c0 + 1 >= span:
            src = bits[1, d, c0]  # union of `span` cells
            c0 += span
        else:
            src = bits[0, d, c0]
            c0 += 1
        for w in range(out.shape[0]):
            out[w] |= src[w]


@numba.njit(cache=True)
def log_mass(par, prefix, d, s, ulo, uhi):
    """log of the histogram mass of DOF d in cells (ulo, uhi) over the samples of the bins in s.

    s must be non-empty. Integer sample counts are summed exactly per run of bins; only the two
    fractional edge cells are scaled, so "no sample in range" gives exactly 0 (→ the floor).
    """
    nb = int(par[P_B])
    cells = int(par[P_C])
    if uhi <= ulo:
        return par[P_LOG_FLOOR]
    fl = int(ulo)
    if fl > cells - 1:
        fl = cells - 1
    fh = int(uhi)
    if fh > cells - 1:
        fh = cells - 1
    frl = ulo - fl
    frh = uhi - fh
    p = prefix[d]
    il = 0
    cl = 0
    ih = 0
    ch = 0
    b = next_set(s, 0, nb)
    while b < nb:
        e = next_clear(s, b, nb)
        il += np.int64(p[e, fl]) - np.int64(p[b, fl])
        cl += (np.int64(p[e, fl + 1]) - np.int64(p[e, fl])) - (np.int64(p[b, fl + 1]) - np.int64(p[b, fl]))
        ih += np.int64(p[e, fh]) - np.int64(p[b, fh])
        ch += (np.int64(p[e, fh + 1]) - np.int64(p[e, fh])) - (np.int64(p[b, fh + 1]) - np.int64(p[b, fh]))
        b = next_set(s, e, nb)
    count = float(ih - il) + (frh * ch - frl * cl)
    if count <= 0.0:
        return par[P_LOG_FLOOR]
    return math.log(count / (popcount_set(s) * par[P_PER_BIN]))


@numba.njit(cache=True)
def cell_range(par, d, x):
    """Clamped cell coordinates of x − ε and x + ε for DOF d."""
    cells = par[P_C]
    eps = par[P_EPS]
    lo = par[P_LO + d]
    inv_w = par[P_INV_W]
    ulo = (x - eps - lo) * inv_w
    uhi = (x + eps - lo) * inv_w
    ulo = min(max(ulo, 0.0), cells)
    uhi = min(max(uhi, 0.0), cells)
    return ulo, uhi


@numba.njit(cache=True)
def _phase_bin(par, rset, slot, scratch, q, nb):
    """Bin most consistent with the newest frame: median of ∩_d T_d (∩ [q, 1] if non-empty);
    if the DOFs never agree, the median of the bins where most DOFs' values occur."""
    j = int(par[P_J])
    inter = rset[slot, j]
    tmp = scratch[j]
    if q > 0 and q < nb:
        suffix_into(tmp, q)
        for w in range(tmp.shape[0]):
            tmp[w] &= inter[w]
        if not is_empty(tmp):
            return median_bit(tmp, nb)
    if not is_empty(inter):
        return median_bit(inter, nb)
    best = 0
    for w in range(tmp.shape[0]):
        tmp[w] = ZERO
    for b in range(nb):
        wi = b >> 6
        bit = U1 << np.uint64(b & 63)
        v = 0
        for d in range(j):
            if scratch[d, wi] & bit:
                v += 1
        if v > best:
            best = v
            for w in range(tmp.shape[0]):
                tmp[w] = ZERO
        if v == best and v > 0:
            tmp[wi] |= bit
    if best == 0:
        return -1
    return median_bit(tmp, nb)


@numba.njit(cache=True)
def _push(par, prefix, bits, rset, rf, frame):
    """Add one frame to the ring and evaluate the window ending at it (results into rf[n])."""
    j = int(par[P_J])
    nb = int(par[P_B])
    nw = int(par[P_W])
    lu = par[P_LOG_UNIFORM]
    n = rset.shape[0] - 1
    k = int(rf[n, M_HEAD])
    count = int(rf[n, M_COUNT]) + 1
    a = rset[k]
    scratch = rset[n]
    for w in range(nw):
        a[0, w] = ONES
    q = 0
    for d in range(j):
        ulo, uhi = cell_range(par, d, frame[d])
        rf[k, d] = ulo
        rf[k, j + d] = uhi
        t = scratch[d]
        time_set_into(par, bits, d, ulo, uhi, t)
        fa = first_bit(a[d], nb)
        rf[k, 3 * j + d] = fa
        rf[k, 2 * j + d] = lu if fa >= nb else log_mass(par, prefix, d, a[d], ulo, uhi)
        ft = first_bit(t, nb)
        if ft > q:
            q = ft
        for w in range(nw):
            a[d + 1, w] = a[d, w] & t[w]
    rf[k, 4 * j] = q

    m = count if count < n else n
    tmp = scratch[j]
    ll = 0.0
    qq = 0  # earlier-time constraint [qq, 1]; 0 = none, nb = empty
    for i in range(m):
        slot = (k - (m - 1) + i) % n
        if qq <= 0:
            for d in range(j):
                ll += rf[slot, 2 * j + d]
        elif qq >= nb:
            ll += j * lu
        else:
            for d in range(j):
                fa = rf[slot, 3 * j + d]
                if fa >= nb or qq <= fa:  # A_d already lies in [qq, 1] (or is empty)
                    ll += rf[slot, 2 * j + d]
                else:
                    suffix_into(tmp, qq)
                    src = rset[slot, d]
                    for w in range(nw):
                        tmp[w] &= src[w]
                    if is_empty(tmp):
                        ll += lu
                    else:
                        ll += log_mass(par, prefix, d, tmp, rf[slot, d], rf[slot, j + d])
        if i < m - 1:
            qs = int(rf[slot, 4 * j])
            if qs > qq:
                qq = qs
    llr = ll - m * j * lu
    if llr >= 0.0:
        prob = 1.0 / (1.0 + math.exp(-llr))
    else:
        e = math.exp(llr)
        prob = e / (1.0 + e)
    pb = _phase_bin(par, rset, k, scratch, qq, nb)
    rf[n, M_HEAD] = (k + 1) % n
    rf[n, M_COUNT] = count
    rf[n, M_LLR] = llr
    rf[n, M_PROB] = prob
    rf[n, M_PHASE] = 0.0 if pb < 0 else (pb + 0.5) / nb
    rf[n, M_WINDOW] = m


@numba.njit(cache=True)
def _state_fits(par, rset, rf):
    j = int(par[P_J])
    return (rset.shape[0] >= 2 and rset.shape[1] == j + 1 and rset.shape[2] == int(par[P_W])
            and rf.shape[0] == rset.shape[0] and rf.shape[1] >= 4 * j + 6)


@numba.njit(_SIG_PUSH, cache=True)
def push_frame(par, prefix, bits, rset, rf, frame):
    """One frame (j,) into the stream. Returns 0, −1 for a wrong width, −2 for a state of another
    shape (it would be written out of bounds), or 1 + the first non-finite column."""
    j = int(par[P_J])
    if not _state_fits(par, rset, rf):
        return -2
    if frame.shape[0] != j:
        return -1
    for d in range(j):
        if not math.isfinite(frame[d]):
            return d + 1
    _push(par, prefix, bits, rset, rf, frame)
    return 0


@numba.njit(_SIG_BATCH, cache=True)
def push_frames(par, prefix, bits, rset, rf, frames, out):
    """Frames (T, j) into the stream, results (T, 3) = [llr, probability, phase] per frame.

    Returns 0, −1 for a wrong width, or 1 + the flat index of the first non-finite value; the
    stream is untouched unless every frame is valid.
    """
    j = int(par[P_J])
    n = rset.shape[0] - 1
    if not _state_fits(par, rset, rf):
        return -2
    if frames.shape[1] != j or out.shape[0] != frames.shape[0] or out.shape[1] != 3:
        return -1
    for r in range(frames.shape[0]):
        for d in range(j):
            if not math.isfinite(frames[r, d]):
                return r * j + d + 1
    for r in range(frames.shape[0]):
        _push(par, prefix, bits, rset, rf, frames[r])
        out[r, 0] = rf[n, M_LLR]
        out[r, 1] = rf[n, M_PROB]
        out[r, 2] = rf[n, M_PHASE]
    return 0


@numba.njit(cache=True)
def time_set(par, bits, d, x, out):
    """Public helper: out = T_d(x), the bins where DOF d takes x ± ε."""
    ulo, uhi = cell_range(par, d, x)
    time_set_into(par, bits, d, ulo, uhi, out)


@numba.njit(cache=True)
def log_mass_of(par, prefix, d, x, s):
    """Public helper: log P(x ± ε | bins s) for DOF d; the uniform's log if s is empty."""
    if is_empty(s):
        return par[P_LOG_UNIFORM]
    ulo, uhi = cell_range(par, d, x)
    return log_mass(par, prefix, d, s, ulo, uhi)
