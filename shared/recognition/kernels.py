"""The compiled §V classifier: per-frame features, the chain rule over a window, the phase.

One code path serves both APIs: :func:`push_frame` adds one frame to a stream's ring buffer and
evaluates the window ending at it; :func:`push_frames` runs the same ``_push`` over a recording.

Chain-rule order (see docs/recognition.md): frames oldest → newest, and within a frame the DOFs
in the primitive's order, so variable (i, d) is conditioned on

* the same-time variables (i, d' < d): the time bins where each of their values occurs;
* every variable of the earlier frames i' < i: [q_min, 1] from the first bin where its value
  occurs (the intersection of those suffixes is the suffix of their largest q_min);

the conditioning sets are intersected; an empty intersection gives the uniform over [−2π, 2π].

Ring-buffer state (per stream, owned by StreamState), n slots plus a scratch slot n:

* ``rset`` uint64 (n + 1, j + 1 + VOTE_PLANES, W): per slot the prefix intersections
  A_d = ∩_{d' < d} T_d' (A_0 = all bins, A_j = all DOFs). In slot n: rows 0..j−1 the newest
  frame's time sets T_d, row j a temporary set, rows j + 1… the bit-sliced phase vote.
* ``rf`` float64 (n + 1, 4j + 6): per slot the clamped cell coordinates of x − ε and x + ε,
  P(x | A_d) (no earlier-time constraint; 0 for a zero mass, ε/2π for the uniform), first bin
  of A_d, q = max_d first(T_d), and Σ_d log P(x | A_d) (zero masses floored);
  row n holds [next slot, frames seen, log-likelihood ratio, probability, phase, window size].

Sets are addressed as (array, slot, row) — never as views — see shared/recognition/bits.py.
``time_set_into`` and ``log_mass`` are the same math as the flat code in ``_push``, kept as
functions for the lookup helpers (``Classifier.time_set`` / ``log_mass``); the tests check the
chain rule computed by ``_push`` against sums of those lookups and against the reference.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from shared.recognition.bits import (
    ONES,
    U1,
    ZERO,
    ctz,
    is_empty,
    median_bit,
    popcount,
    suffix_word,
)
from shared.recognition.raw import address, cast
from shared.recognition.tables import (
    P_B,
    P_C,
    P_EPS,
    P_INV_W,
    P_J,
    P_LO,
    P_LOG_FLOOR,
    P_LOG_UNIFORM,
    P_NBITS,
    P_PER_BIN,
    P_SPAN,
    P_W,
)

# Row-n fields of rf.
M_HEAD, M_COUNT, M_LLR, M_PROB, M_PHASE, M_WINDOW = 0, 1, 2, 3, 4, 5
#: Bit planes of the phase vote counter: up to 2**8 − 1 DOFs.
VOTE_PLANES = 8
MAX_DOFS = 2**VOTE_PLANES - 1

_JIT = dict(cache=True, error_model="numpy")
_INLINE = dict(cache=True, inline="always", error_model="numpy")
# push_frame returns (status, probability, log-likelihood ratio, phase, frames seen): a tuple of
# scalars boxes faster than reading them back out of rf from Python. Four array arguments only
# (parameters, tables, stream state, frame), because each costs dispatch time.
_SIG_PUSH = "Tuple((int64, float64, float64, float64, int64))(float64[::1], uint64[::1], uint64[::1], float64[::1])"
_SIG_BATCH = "int64(float64[::1], uint64[::1], uint64[::1], float64[:, ::1], float64[:, ::1])"


def state_shapes(n: int, j: int, words: int) -> tuple[tuple[int, int, int], tuple[int, int]]:
    """Shapes of (rset, rf) for a stream of window n over j DOFs; both live in one uint64
    buffer of ``state_size`` words (rset first, then rf as float64)."""
    return (n + 1, j + 1 + VOTE_PLANES, words), (n + 1, 4 * j + 6)


def state_size(n: int, j: int, words: int) -> int:
    (a, b, c), (d, e) = state_shapes(n, j, words)
    return a * b * c + d * e


@numba.njit(**_INLINE)
def _tables(par, tab):
    """(prefix, bits) as unowned views of the packed table buffer (see raw.py)."""
    j = int(par[P_J])
    nb = int(par[P_B])
    nw = int(par[P_W])
    cells = int(par[P_C])
    nbits = int(par[P_NBITS])
    bits = numba.carray(address(tab, 0), (j, cells, 3, nw))
    prefix = numba.carray(cast(address(tab, nbits), np.int32), (j, nb + 1, cells + 1))
    return prefix, bits


@numba.njit(**_INLINE)
def _state(par, buf):
    """(rset, rf, ok) unowned views of a stream's state buffer; ok is False if its size does not
    fit this classifier (the views are then empty)."""
    j = int(par[P_J])
    nw = int(par[P_W])
    rows = j + 1 + VOTE_PLANES
    cols = 4 * j + 6
    per_slot = rows * nw + cols
    slots = buf.shape[0] // per_slot
    ok = slots >= 2 and slots * per_slot == buf.shape[0]
    if not ok:
        slots = 0
    rset = numba.carray(address(buf, 0), (slots, rows, nw))
    rf = numba.carray(cast(address(buf, slots * rows * nw), np.float64), (slots, cols))
    return rset, rf, ok


@numba.njit(**_INLINE)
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


@numba.njit(**_INLINE)
def time_set_into(par, bits, d, ulo, uhi, dst, k, r):
    """dst[k, r] = bins where DOF d has histogram mass in the clamped cell range (ulo, uhi)."""
    cells = int(par[P_C])
    span = int(par[P_SPAN])
    nw = dst.shape[2]
    for w in range(nw):
        dst[k, r, w] = ZERO
    if uhi <= ulo:
        return
    c0 = int(math.floor(ulo))
    c1 = int(math.ceil(uhi)) - 1
    if c1 > cells - 1:
        c1 = cells - 1
    ncell = c1 - c0 + 1
    if ncell == span or ncell == span + 1:
        # The usual case (2s or 2s + 1 cells): the precomputed union of that many cells from c0.
        for w in range(nw):
            dst[k, r, w] = bits[d, c0, ncell - span + 1, w]
        return
    while c0 <= c1:  # near the table edges after clamping
        if c1 - c0 + 1 >= span:
            for w in range(nw):
                dst[k, r, w] |= bits[d, c0, 1, w]
            c0 += span
        else:
            for w in range(nw):
                dst[k, r, w] |= bits[d, c0, 0, w]
            c0 += 1


@numba.njit(**_INLINE)
def _word_runs(prefix, d, x, prev, nxt, base, fl, fh, il, cl, ih, ch):
    """Add one 64-bin word's runs to the prefix-sum tallies of DOF d (cells fl, fh).

    The count over a run of bins [b, e) is prefix row e minus row b, so each run start subtracts
    and each run end adds; ``prev``/``nxt`` are the neighbouring words, so runs may cross words.
    """
    starts = x & ~((x << U1) | (prev >> np.uint64(63)))  # first bin of each run
    ends = x & ~((x >> U1) | (nxt << np.uint64(63)))  # last bin of each run
    while starts != ZERO:
        b = base + ctz(starts)
        a0 = np.int64(prefix[d, b, fl])
        b0 = np.int64(prefix[d, b, fh])
        il -= a0
        cl -= np.int64(prefix[d, b, fl + 1]) - a0
        ih -= b0
        ch -= np.int64(prefix[d, b, fh + 1]) - b0
        starts &= starts - U1
    while ends != ZERO:
        e = base + ctz(ends) + 1
        a0 = np.int64(prefix[d, e, fl])
        b0 = np.int64(prefix[d, e, fh])
        il += a0
        cl += np.int64(prefix[d, e, fl + 1]) - a0
        ih += b0
        ch += np.int64(prefix[d, e, fh + 1]) - b0
        ends &= ends - U1
    return il, cl, ih, ch


@numba.njit(**_INLINE)
def log_mass(par, prefix, d, s, k, r, ulo, uhi):
    """log of the histogram mass of DOF d in cells (ulo, uhi) over the samples of the bins in
    the non-empty set s[k, r].

    The count over a run of bins [b, e) is row e minus row b of the 2-D prefix sum, so the total
    is Σ over run ends − Σ over run starts, both read straight off bit masks. Integer counts are
    summed exactly; only the two fractional edge cells are scaled, so "no sample in range" is
    exactly 0 (→ the floor).
    """
    nw = s.shape[2]
    cells = prefix.shape[2] - 1
    if uhi <= ulo:
        return par[P_LOG_FLOOR]
    fl = min(int(ulo), cells - 1)
    fh = min(int(uhi), cells - 1)
    il = 0
    cl = 0
    ih = 0
    ch = 0
    nbins = 0
    prev = ZERO
    for w in range(nw):
        x = s[k, r, w]
        nxt = s[k, r, w + 1] if w + 1 < nw else ZERO
        nbins += popcount(x)
        il, cl, ih, ch = _word_runs(prefix, d, x, prev, nxt, w << 6, fl, fh, il, cl, ih, ch)
        prev = x
    count = float(ih - il) + ((uhi - fh) * ch - (ulo - fl) * cl)
    if count <= 0.0:
        return par[P_LOG_FLOOR]
    return math.log(count / (nbins * par[P_PER_BIN]))


@numba.njit(**_INLINE)
def _phase_bin(par, rset, slot, q, nb):
    """Bin most consistent with the newest frame: median of ∩_d T_d (∩ [q, 1] if non-empty);
    if the DOFs never agree, the median of the bins where the most DOFs' values occur."""
    j = int(par[P_J])
    nw = rset.shape[2]
    n = rset.shape[0] - 1
    tmp = j  # scratch row of slot n
    if q > 0 and q < nb:
        for w in range(nw):
            rset[n, tmp, w] = rset[slot, j, w] & suffix_word(w, q)
        if not is_empty(rset, n, tmp):
            return median_bit(rset, n, tmp, nb)
    if not is_empty(rset, slot, j):
        return median_bit(rset, slot, j, nb)
    # Vote: per bin, the number of DOFs whose value occurs there, bit-sliced (plane p holds bit p
    # of every bin's count), so adding a set is a ripple-carry over a few words.
    planes = 1
    while (1 << planes) <= j:
        planes += 1
    v0 = j + 1
    for p in range(planes):
        for w in range(nw):
            rset[n, v0 + p, w] = ZERO
    for d in range(j):
        for w in range(nw):
            carry = rset[n, d, w]
            p = 0
            while carry != ZERO and p < planes:
                t = rset[n, v0 + p, w] & carry
                rset[n, v0 + p, w] ^= carry
                carry = t
                p += 1
    # Bins of maximal count: from the top plane down, keep the candidates having the bit
    # whenever at least one candidate has it.
    for w in range(nw):
        rset[n, tmp, w] = ONES
    found = False
    for p in range(planes - 1, -1, -1):
        any_set = False
        for w in range(nw):
            if rset[n, tmp, w] & rset[n, v0 + p, w]:
                any_set = True
        if any_set:
            found = True
            for w in range(nw):
                rset[n, tmp, w] &= rset[n, v0 + p, w]
    if not found:
        return -1  # no DOF's value occurs anywhere
    return median_bit(rset, n, tmp, nb)


@numba.njit(**_INLINE)
def _push(par, prefix, bits, rset, rf, frames, row):
    """Add frames[row] to the ring and evaluate the window ending at it (results into rf[n]).

    Written out flat on purpose: every small helper that takes an array costs numba an atomic
    reference-count increment and decrement per call, which measured as a quarter of the time.
    """
    j = int(par[P_J])
    nb = int(par[P_B])
    nw = rset.shape[2]
    lu = par[P_LOG_UNIFORM]
    floor = par[P_LOG_FLOOR]
    per_bin = par[P_PER_BIN]
    span = int(par[P_SPAN])
    cells = prefix.shape[2] - 1
    n = rset.shape[0] - 1
    k = int(rf[n, M_HEAD])
    count = int(rf[n, M_COUNT]) + 1
    # Pass 1: cell ranges and time sets T_d (into the scratch slot n); the table loads of
    # different DOFs are independent, so the CPU overlaps them.
    for d in range(j):
        ulo, uhi = cell_range(par, d, frames[row, d])
        rf[k, d] = ulo
        rf[k, j + d] = uhi
        for w in range(nw):
            rset[n, d, w] = ZERO
        if uhi <= ulo:
            continue
        c0 = int(math.floor(ulo))
        c1 = min(int(math.ceil(uhi)) - 1, cells - 1)
        ncell = c1 - c0 + 1
        if ncell == span or ncell == span + 1:
            # Usual case (2s or 2s + 1 cells): the precomputed union of that many cells from c0.
            for w in range(nw):
                rset[n, d, w] = bits[d, c0, ncell - span + 1, w]
        else:  # near the table edges after clamping
            while c0 <= c1:
                if c1 - c0 + 1 >= span:
                    for w in range(nw):
                        rset[n, d, w] |= bits[d, c0, 1, w]
                    c0 += span
                else:
                    for w in range(nw):
                        rset[n, d, w] |= bits[d, c0, 0, w]
                    c0 += 1
    # Pass 2: prefix intersections A_d, their first bins, and q = max_d first(T_d).
    q = 0
    for w in range(nw):
        rset[k, 0, w] = ONES
    for d in range(j):
        ft = nb
        fa = nb
        for w in range(nw):
            if rset[n, d, w] != ZERO:
                ft = (w << 6) + ctz(rset[n, d, w])
                break
        for w in range(nw):
            if rset[k, d, w] != ZERO:
                fa = (w << 6) + ctz(rset[k, d, w])
                break
        if ft > q:
            q = ft
        rf[k, 3 * j + d] = fa
        for w in range(nw):
            rset[k, d + 1, w] = rset[k, d, w] & rset[n, d, w]
    rf[k, 4 * j] = q

    # Pass 3: the probabilities. Position −1 is the new frame without an earlier-time
    # constraint (its masses are stored in rf for the windows to come, with their log-sum);
    # positions 0..m−1 are the current window. Masses are multiplied in linear space and logged
    # once per product (folded into the log sum whenever it leaves [1e-200, 1e200], far from
    # under/overflow), zero masses counted apart: log space, with one log instead of j.
    eu = par[P_EPS] / (2.0 * math.pi)  # mass of x ± ε under U(−2π, 2π)
    m = count if count < n else n
    ll = 0.0
    qq = 0  # earlier-time constraint [qq, 1]; 0 = none, nb = empty
    for i in range(-1, m):
        if i < 0:
            slot = k
            qv = 0
        else:
            slot = k - (m - 1) + i
            if slot < 0:
                slot += n
            qv = qq
        if i >= 0 and qq <= 0:
            ll += rf[slot, 4 * j + 1]
        elif i >= 0 and qq >= nb:
            ll += j * lu
        else:
            prod = 1.0
            acc = 0.0
            if i >= 0:
                acc = rf[slot, 4 * j + 1]  # start from the stored sum; replace what the suffix changes
            for d in range(j):
                if prod < 1e-200 or prod > 1e200:  # fold into the log sum long before under/overflow
                    acc += math.log(prod)
                    prod = 1.0
                fa = rf[slot, 3 * j + d]
                if fa >= nb:  # A_d is empty: the uniform
                    if i < 0:
                        rf[slot, 2 * j + d] = eu
                        prod *= eu
                    continue
                if i >= 0 and qv <= fa:  # A_d already lies in [qv, 1]: the stored mass stands
                    continue
                # ∫ histogram of DOF d over (ulo, uhi) given time in A_d ∩ [qv, 1]: the count over
                # a run of bins [b, e) is prefix row e minus row b, so the total is Σ over run ends
                # − Σ over run starts, read off bit masks. Integer counts are summed exactly; only
                # the fractional edge cells are scaled, so "no sample" is exactly 0.
                ulo = rf[slot, d]
                uhi = rf[slot, j + d]
                mass = eu  # if A_d ∩ [qv, 1] turns out empty
                if uhi <= ulo:  # x ± ε lies outside the table: zero mass, unless the set is empty
                    for w in range(nw):
                        if rset[slot, d, w] & suffix_word(w, qv):
                            mass = 0.0
                            break
                else:
                    fl = min(int(ulo), cells - 1)
                    fh = min(int(uhi), cells - 1)
                    il = 0
                    cl = 0
                    ih = 0
                    ch = 0
                    nbins = 0
                    prev = ZERO
                    for w in range(nw):
                        x = rset[slot, d, w] & suffix_word(w, qv)
                        nxt = (rset[slot, d, w + 1] & suffix_word(w + 1, qv)) if w + 1 < nw else ZERO
                        nbins += popcount(x)
                        il, cl, ih, ch = _word_runs(prefix, d, x, prev, nxt, w << 6, fl, fh, il, cl, ih, ch)
                        prev = x
                    if nbins > 0:
                        cnt = float(ih - il) + ((uhi - fh) * ch - (ulo - fl) * cl)
                        mass = cnt / (nbins * per_bin) if cnt > 0.0 else 0.0
                if i < 0:
                    rf[slot, 2 * j + d] = mass
                    if mass > 0.0:
                        prod *= mass
                    else:
                        acc += floor
                else:
                    old = rf[slot, 2 * j + d]
                    if old == mass:
                        continue
                    # Swap the stored mass for the constrained one (old > 0 here unless the
                    # constrained set is empty, which turns a zero into the uniform).
                    if old > 0.0:
                        if mass > 0.0:
                            prod *= mass / old
                        else:
                            acc += floor - math.log(old)
                    else:
                        acc += math.log(mass) - floor
            total = acc + math.log(prod)
            if i < 0:
                rf[slot, 4 * j + 1] = total
            else:
                ll += total
        if 0 <= i < m - 1:
            qs = int(rf[slot, 4 * j])
            if qs > qq:
                qq = qs
    llr = ll - m * j * lu
    if llr >= 0.0:
        prob = 1.0 / (1.0 + math.exp(-llr))
    else:
        ex = math.exp(llr)
        prob = ex / (1.0 + ex)
    pb = _phase_bin(par, rset, k, qq, nb)
    rf[n, M_HEAD] = k + 1 if k + 1 < n else 0
    rf[n, M_COUNT] = count
    rf[n, M_LLR] = llr
    rf[n, M_PROB] = prob
    rf[n, M_PHASE] = 0.0 if pb < 0 else (pb + 0.5) / nb
    rf[n, M_WINDOW] = m


@numba.njit(_SIG_PUSH, **_JIT)
def push_frame(par, tab, state, frame):
    """One frame (j,) into the stream → (status, probability, llr, phase, frames seen).

    status is 0, −1 for a wrong width, −2 for a state of another shape (it would be written out
    of bounds), or 1 + the first non-finite column; the stream is untouched unless it is 0.
    """
    j = int(par[P_J])
    rset, rf, ok = _state(par, state)
    if not ok:
        return -2, 0.0, 0.0, 0.0, 0
    if frame.shape[0] != j:
        return -1, 0.0, 0.0, 0.0, 0
    for d in range(j):
        if not math.isfinite(frame[d]):
            return d + 1, 0.0, 0.0, 0.0, 0
    prefix, bits = _tables(par, tab)
    p = numba.carray(address(par, 0), (par.shape[0],))
    _push(p, prefix, bits, rset, rf, numba.carray(address(frame, 0), (1, j)), 0)
    n = rset.shape[0] - 1
    return 0, rf[n, M_PROB], rf[n, M_LLR], rf[n, M_PHASE], int(rf[n, M_COUNT])


@numba.njit(_SIG_BATCH, **_JIT)
def push_frames(par, tab, state, frames, out):
    """Frames (T, j) into the stream, results (T, 3) = [llr, probability, phase] per frame.

    Returns 0, −1 for a wrong width, −2 for a state of another shape, or 1 + the flat index of
    the first non-finite value; the stream is untouched unless every frame is valid.
    """
    j = int(par[P_J])
    rset, rf, ok = _state(par, state)
    if not ok:
        return -2
    n = rset.shape[0] - 1
    if frames.shape[1] != j or out.shape[0] != frames.shape[0] or out.shape[1] != 3:
        return -1
    for r in range(frames.shape[0]):
        for d in range(j):
            if not math.isfinite(frames[r, d]):
                return r * j + d + 1
    prefix, bits = _tables(par, tab)
    p = numba.carray(address(par, 0), (par.shape[0],))
    fr = numba.carray(address(frames, 0), (frames.shape[0], j))
    for r in range(frames.shape[0]):
        _push(p, prefix, bits, rset, rf, fr, r)
        out[r, 0] = rf[n, M_LLR]
        out[r, 1] = rf[n, M_PROB]
        out[r, 2] = rf[n, M_PHASE]
    return 0


@numba.njit(**_JIT)
def time_set(par, bits, d, x, out):
    """Public helper: out (1, 1, W) = T_d(x), the bins where DOF d takes x ± ε."""
    ulo, uhi = cell_range(par, d, x)
    time_set_into(par, bits, d, ulo, uhi, out, 0, 0)


@numba.njit(**_JIT)
def log_mass_of(par, prefix, d, x, s):
    """Public helper: log P(x ± ε | bins s (1, 1, W)) for DOF d; the uniform's log if s is empty."""
    if is_empty(s, 0, 0):
        return par[P_LOG_UNIFORM]
    ulo, uhi = cell_range(par, d, x)
    return log_mass(par, prefix, d, s, 0, 0, ulo, uhi)
