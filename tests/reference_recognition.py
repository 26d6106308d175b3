"""A slow, obvious pure-Python version of the §V classifier, to check the compiled one.

It starts from the raw mixture-space samples (not the compiled tables) and follows the paper
literally with Python sets: for each variable of the window, list its conditioning sets
(same-time → the time bins where that value occurs; earlier-time → [q_min, 1] from the first such
bin), intersect them, and integrate the value histogram over [x − ε, x + ε] restricted to the
intersection (uniform over [−2π, 2π] if it is empty). Only the discretization (time bins, value
cells of lo + c·w, the log floor) is shared with the fast code, because it is part of the math.

Usage::

    ref = ReferenceClassifier(values, settings, lo, inv_w, cells, epsilon)
    llr, prob, phase = ref.classify(frames, n)
"""

from __future__ import annotations

import math
from collections import defaultdict
from functools import lru_cache

LOG_FLOOR = math.log(5e-324)


class ReferenceClassifier:
    def __init__(self, values, settings, lo, inv_w, cells, epsilon):
        self.m, self.ts, self.j = values.shape
        self.nbins = settings.time_bins
        self.per_bin = self.m * settings.samples_per_bin
        self.lo = [float(v) for v in lo]
        self.inv_w = float(inv_w)
        self.cells = int(cells)
        self.eps = float(epsilon)
        self.log_uniform = math.log(2 * self.eps / (4 * math.pi))  # U(−2π, 2π) over x ± ε
        # hist[d][(bin, cell)] = number of samples
        self.hist = [defaultdict(int) for _ in range(self.j)]
        for d in range(self.j):
            for mi in range(self.m):
                for ti in range(self.ts):
                    c = math.floor((float(values[mi, ti, d]) - self.lo[d]) * self.inv_w)
                    c = min(max(c, 0), self.cells - 1)
                    self.hist[d][(ti // settings.samples_per_bin, c)] += 1

    def cell_range(self, d, x):
        ulo = (x - self.eps - self.lo[d]) * self.inv_w
        uhi = (x + self.eps - self.lo[d]) * self.inv_w
        return min(max(ulo, 0.0), float(self.cells)), min(max(uhi, 0.0), float(self.cells))

    @staticmethod
    def overlap(c, ulo, uhi):
        """Length of cell [c, c + 1] inside [ulo, uhi], in cells."""
        return max(0.0, min(c + 1.0, uhi) - max(float(c), ulo))

    @lru_cache(maxsize=None)
    def time_set(self, d, x):
        """Bins in which the histogram of DOF d has mass in [x − ε, x + ε]."""
        ulo, uhi = self.cell_range(d, x)
        return frozenset(b for (b, c), cnt in self.hist[d].items() if cnt > 0 and self.overlap(c, ulo, uhi) > 0)

    def probability(self, d, x, bins):
        """∫ over [x − ε, x + ε] of the normalized histogram of DOF d over the samples in ``bins``."""
        ulo, uhi = self.cell_range(d, x)
        total = sum(cnt * self.overlap(c, ulo, uhi) for (b, c), cnt in self.hist[d].items() if b in bins)
        return total / (len(bins) * self.per_bin)

    def window_log_likelihood(self, window):
        ll = 0.0
        for i, frame in enumerate(window):
            for d in range(self.j):
                conditions = [self.time_set(e, float(frame[e])) for e in range(d)]  # same time
                for earlier in window[:i]:  # earlier time: [q_min, 1]
                    for e in range(self.j):
                        ts = self.time_set(e, float(earlier[e]))
                        conditions.append(frozenset(range(min(ts), self.nbins)) if ts else frozenset())
                s = set(range(self.nbins))
                for c in conditions:
                    s &= c
                if not s:
                    ll += self.log_uniform
                else:
                    p = self.probability(d, float(frame[d]), s)
                    ll += math.log(p) if p > 0 else LOG_FLOOR
        return ll

    def phase(self, window):
        latest = window[-1]
        inter = set(range(self.nbins))
        for d in range(self.j):
            inter &= self.time_set(d, float(latest[d]))
        q = 0
        for earlier in window[:-1]:
            for e in range(self.j):
                ts = self.time_set(e, float(earlier[e]))
                q = max(q, min(ts) if ts else self.nbins)
        constrained = {b for b in inter if b >= q}
        if q < self.nbins and constrained:
            chosen = constrained
        elif inter:
            chosen = inter
        else:
            votes = [sum(b in self.time_set(d, float(latest[d])) for d in range(self.j)) for b in range(self.nbins)]
            best = max(votes)
            if best == 0:
                return 0.0
            chosen = {b for b in range(self.nbins) if votes[b] == best}
        ordered = sorted(chosen)
        return (ordered[(len(ordered) - 1) // 2] + 0.5) / self.nbins

    def classify(self, frames, n):
        """Per frame (llr, probability, phase) over the last min(n, frames seen) frames."""
        out = []
        for t in range(len(frames)):
            window = [frames[i] for i in range(max(0, t - n + 1), t + 1)]
            llr = self.window_log_likelihood(window) - len(window) * self.j * self.log_uniform
            prob = 1.0 / (1.0 + math.exp(-llr)) if llr >= 0 else math.exp(llr) / (1.0 + math.exp(llr))
            out.append((llr, prob, self.phase(window)))
        return out
