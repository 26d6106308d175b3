"""The baseline: a streaming subsequence-DTW spotter over each primitive's exemplars (numba).

For every exemplar (sampled at the stream's frame rate over its own duration, on the primitive's
DOFs) the spotter keeps one open-begin DTW column (SPRING-style: a match may start at any frame)
and advances it by exactly one column per incoming frame: cell i holds the cost of the best
warping path that ends now on template sample i, with its length in frames. Every step consumes
one frame and moves 0, 1 or 2 template samples (the stream may pause, or run up to twice as fast
as the exemplar; no step moves the template without a frame, so standing still cannot walk a
template forward for free). The local cost is the mean squared angle difference over the
primitive's DOFs; a path's score is its cost per frame, ``sqrt(D / L)`` (an RMS angle, radians),
so templates of any length compare; each cell keeps the predecessor with the lowest score.

Per frame, a primitive's score is its best exemplar's best prefix score, *gated*: only template
positions past the first sample where the exemplar has moved ``gate_deg`` away from its start,
and only while the current frame itself is ``gate_deg`` away from that start (every primitive
starts at the guard, so without the gate a robot standing at the guard would match every
primitive's first samples almost perfectly). The decision: the primitive with the
lowest score says yes when that score is below the threshold, every other says no. The one
threshold is tuned on a training split (:func:`tune_threshold`, best per-frame accuracy).

Usage::

    spotter = DtwSpotter(primitives, rate_hz=100.0)
    scores = spotter.scores(frames_132)            # (T, k) RMS rad, inf where no path passes the gate
    decisions = spotter.decide(scores, threshold)  # (T, k) bool
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from shared import ares
from shared.evaluation.metrics import accuracy
from shared.primitive import Primitive

DEFAULT_GATE_DEG = 5.0


@numba.njit(cache=True)
def _spot(frames: np.ndarray, templates: np.ndarray, offsets: np.ndarray, gates: np.ndarray,
          gate: float) -> np.ndarray:
    """(T,) best gated prefix score sqrt(D/L) over the templates, one DTW column per frame."""
    T, j = frames.shape
    M = templates.shape[0]
    E = offsets.shape[0] - 1
    d_prev = np.full(M, np.inf)
    l_prev = np.zeros(M)
    d_cur = np.empty(M)
    l_cur = np.empty(M)
    out = np.full(T, np.inf)
    for t in range(T):
        best = np.inf
        for e in range(E):
            a, b = offsets[e], offsets[e + 1]
            away = 0.0  # how far the frame is from the exemplar's start (max over DOFs)
            for k in range(j):
                away = max(away, abs(frames[t, k] - templates[a, k]))
            for i in range(a, b):
                cost = 0.0
                for k in range(j):
                    diff = frames[t, k] - templates[i, k]
                    cost += diff * diff
                cost /= j
                if i == a:  # open begin: a path may start here at any frame
                    dd, ll = 0.0, 0.0
                    if d_prev[i] < np.inf and d_prev[i] / l_prev[i] < cost:  # or go on from the last frame
                        dd, ll = d_prev[i], l_prev[i]
                else:
                    dd, ll = d_prev[i - 1], l_prev[i - 1]  # diagonal: both advance
                    if d_prev[i] < np.inf and (dd == np.inf or d_prev[i] * ll < dd * l_prev[i]):
                        dd, ll = d_prev[i], l_prev[i]  # the stream advances, the template waits
                    if i - 2 >= a and d_prev[i - 2] < np.inf and (dd == np.inf or d_prev[i - 2] * ll < dd * l_prev[i - 2]):
                        dd, ll = d_prev[i - 2], l_prev[i - 2]  # the template skips a sample (stream up to 2x faster)
                d_cur[i] = dd + cost
                l_cur[i] = ll + 1.0
                if i >= gates[e] and away >= gate:
                    s = d_cur[i] / l_cur[i]
                    if s < best:
                        best = s
        for i in range(M):
            d_prev[i] = d_cur[i]
            l_prev[i] = l_cur[i]
        out[t] = np.sqrt(best)
    return out


class DtwSpotter:
    """Templates of every primitive at one frame rate; scores and decisions for 132-DOF frames."""

    def __init__(self, primitives: Sequence[Primitive], rate_hz: float, gate_deg: float = DEFAULT_GATE_DEG) -> None:
        if not primitives:
            raise ValueError("the spotter needs at least one primitive")
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.primitives = tuple(p.name for p in primitives)
        self.rate_hz = float(rate_hz)
        self.gate = np.radians(gate_deg)
        self._columns, self._templates, self._offsets, self._gates = [], [], [], []
        for p in primitives:
            self._columns.append(np.array([ares.DOF_NAMES.index(d) for d in p.dofs], dtype=np.intp))
            parts, offsets, gates = [], [0], []
            for e, ex in enumerate(p.exemplars):
                m = max(2, int(round(ex.duration_s * rate_hz)) + 1)
                traj = p.exemplar_trajectory(e, np.linspace(0.0, 1.0, m))
                moved = np.flatnonzero(np.abs(traj - traj[0]).max(axis=1) >= self.gate)
                gates.append(offsets[-1] + (int(moved[0]) if moved.size else m - 1))
                parts.append(traj)
                offsets.append(offsets[-1] + m)
            self._templates.append(np.ascontiguousarray(np.vstack(parts)))
            self._offsets.append(np.array(offsets, dtype=np.int64))
            self._gates.append(np.array(gates, dtype=np.int64))

    @property
    def template_samples(self) -> int:
        return int(sum(t.shape[0] for t in self._templates))

    def scores(self, frames: np.ndarray) -> np.ndarray:
        """(T, k) RMS-angle scores (rad) for frames (T, 132) of one stream, from a fresh start."""
        frames = np.asarray(frames, dtype=np.float64)
        if frames.ndim != 2 or frames.shape[1] != ares.DOF_COUNT:
            raise ValueError(f"frames must be (T, {ares.DOF_COUNT}), got {frames.shape}")
        out = np.empty((frames.shape[0], len(self.primitives)))
        for c, (cols, tpl, off, gates) in enumerate(zip(self._columns, self._templates, self._offsets, self._gates)):
            out[:, c] = _spot(np.ascontiguousarray(frames[:, cols]), tpl, off, gates, self.gate)
        return out

    @staticmethod
    def decide(scores: np.ndarray, threshold: float) -> np.ndarray:
        """(T, k): only the best-scoring primitive, and only when its score is below the threshold."""
        scores = np.asarray(scores)
        out = np.zeros(scores.shape, dtype=bool)
        if scores.shape[1] == 0:
            return out
        best = np.argmin(scores, axis=1)
        rows = np.arange(scores.shape[0])
        out[rows, best] = scores[rows, best] < threshold
        return out


def tune_threshold(scores: Sequence[np.ndarray], labels: Sequence[np.ndarray], classes: Sequence[str],
                   candidates: int = 200) -> tuple[float, float]:
    """The threshold with the best per-frame accuracy over the (training) clips; (threshold, accuracy)."""
    finite = np.concatenate([s.min(axis=1) for s in scores])
    finite = finite[np.isfinite(finite)]
    q = np.unique(np.quantile(finite, np.linspace(0.0, 1.0, candidates))) if finite.size else np.zeros(0)
    grid = np.unique(np.concatenate([[0.0], q * (1 + 1e-9) + 1e-12]))  # "score < th": just above each quantile
    all_labels = np.concatenate(labels)
    best = (0.0, -1.0)
    for th in grid:
        dec = np.concatenate([DtwSpotter.decide(s, th) for s in scores])
        acc = accuracy(dec, all_labels, classes) or 0.0
        if acc > best[1]:
            best = (float(th), float(acc))
    return best
