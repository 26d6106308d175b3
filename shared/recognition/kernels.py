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

from numba.cpython.unsafe.numbers import trailing_zeros

from shared.recognition.bits import (
    ONES,
    ZERO,
    U1,
    first_bit,
    is_empty,
    median_bit,
    next_clear,
    next_set,
    popcount,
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


@numba.njit(cache=True, inline="always")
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
    if c1 - c0 + 1 >= span and c1 - c0 + 1 <= span + 1:
        # The usual case (2s or 2s + 1 cells): one window word-set and the last cell's, which
        # the window already contains when there are exactly 2s cells.
        win = bits[1, d, c0]
        last = bits[0, d, c1]
        for w in range(out.shape[0]):
            out[w] = win[w] | last[w]
        return
    while c0 <= c1:
        if c1 - c0 + 1 >= span:
            src = bits[1, d, c0]  # union of `span` cells
            c0 += span
        else:
            src = bits[0, d, c0]
            c0 += 1
        for w in range(out.shape[0]):
            out[w] |= src[w]


@numba.njit(cache=True, inline="always")
def log_mass(par, prefix, d, s, ulo, uhi):
    """log of the histogram mass of DOF d in cells (ulo, uhi) over the samples of the bins in s.

    s must be non-empty. The count over a run of bins [b, e) is row e minus row b of the 2-D
    prefix sum, so the total is Σ over run ends − Σ over run starts: both are read straight off
    bit masks, without pairing runs. Integer counts are summed exactly; only the two fractional
    edge cells are scaled, so "no sample in range" gives exactly 0 (→ the floor).
    """
    nw = int(par[P_W])
    cells = int(par[P_C])
    if uhi <= ulo:
        return par[P_LOG_FLOOR]
    fl = int(ulo)
    if fl > cells - 1:
        fl = cells - 1
    fh = int(uhi)
    if fh > cells - 1:
        fh = cells - 1
    p = prefix[d]
    il = 0
    cl = 0
    ih = 0
    ch = 0
    nbins = 0
    for w in range(nw):
        x = s[w]
        if x == ZERO:
            continue
        nbins += popcount(x)
        carry_in = (s[w - 1] >> np.uint64(63)) if w > 0 else ZERO
        carry_out = (s[w + 1] << np.uint64(63)) if w + 1 < nw else ZERO
        starts = x & ~((x << U1) | carry_in)  # first bin of each run
        ends = x & ~((x >> U1) | carry_out)  # last bin of each run
        base = w << 6
        while starts != ZERO:
            r = base + int(trailing_zeros(starts))
            a0 = np.int64(p[r, fl])
            b0 = np.int64(p[r, fh])
            il -= a0
            cl -= np.int64(p[r, fl + 1]) - a0
            ih -= b0
            ch -= np.int64(p[r, fh + 1]) - b0
            starts &= starts - U1
        while ends != ZERO:
            r = base + int(trailing_zeros(ends)) + 1
            a0 = np.int64(p[r, fl])
            b0 = np.int64(p[r, fh])
            il += a0
            cl += np.int64(p[r, fl + 1]) - a0
            ih += b0
            ch += np.int64(p[r, fh + 1]) - b0
            ends &= ends - U1
    count = float(ih - il) + (frh_of(uhi, fh) * ch - frl_of(ulo, fl) * cl)
    if count <= 0.0:
        return par[P_LOG_FLOOR]
    return math.log(count / (nbins * par[P_PER_BIN]))


@numba.njit(cache=True, inline="always")
def frl_of(ulo, fl):
    return ulo - fl


@numba.njit(cache=True, inline="always")
def frh_of(uhi, fh):
    return uhi - fh


@numba.njit(cache=True, inline="always")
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
    nw = int(par[P_W])
    inter = rset[slot, j]
    tmp = scratch[j]
    if q > 0 and q < nb:
        suffix_into(tmp, q)
        for w in range(nw):
            tmp[w] &= inter[w]
        if not is_empty(tmp):
            return median_bit(tmp, nb)
    if not is_empty(inter):
        return median_bit(inter, nb)
    # Vote: per bin, the number of DOFs whose value occurs there, kept bit-sliced (plane p holds
    # bit p of every bin's count), so adding a set is a ripple-carry over a few words.
    planes = 1
    while (1 << planes) <= j:
        planes += 1
    cnt = np.zeros((planes, nw), dtype=np.uint64)
    for d in range(j):
        for w in range(nw):
            carry = scratch[d, w]
            p = 0
            while carry != ZERO and p < planes:
                t = cnt[p, w] & carry
                cnt[p, w] ^= carry
                carry = t
                p += 1
    # Bins of maximal count: walk the planes from the top, keeping the candidates that have the
    # bit whenever at least one candidate has it.
    for w in range(nw):
        tmp[w] = ONES
    found = False
    for p in range(planes - 1, -1, -1):
        any_set = False
        for w in range(nw):
            if tmp[w] & cnt[p, w]:
                any_set = True
        if any_set:
            found = True
            for w in range(nw):
                tmp[w] &= cnt[p, w]
    if not found:
        return -1  # no DOF's value occurs anywhere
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
    # Three passes rather than one, so the table loads of different DOFs are independent and
    # the CPU keeps many in flight (one pass chains every DOF's loads on the previous DOF's set).
    for d in range(j):
        ulo, uhi = cell_range(par, d, frame[d])
        rf[k, d] = ulo
        rf[k, j + d] = uhi
        time_set_into(par, bits, d, ulo, uhi, scratch[d])
    q = 0
    for d in range(j):
        t = scratch[d]
        ft = first_bit(t, nb)
        if ft > q:
            q = ft
        rf[k, 3 * j + d] = first_bit(a[d], nb)
        for w in range(nw):
            a[d + 1, w] = a[d, w] & t[w]
    rf[k, 4 * j] = q
    for d in range(j):
        rf[k, 2 * j + d] = lu if rf[k, 3 * j + d] >= nb else log_mass(par, prefix, d, a[d], rf[k, d], rf[k, j + d])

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
