"""The §V Bayesian classifier of one primitive: batch and incremental APIs over one kernel.

Usage::

    clf = Classifier(Primitive.load("models/primitives/jab.json"), n=2)
    res = clf.batch(frames)                 # frames (T, j) radians, columns = clf.dofs
    res.probability, res.decision, res.phase
    state = clf.new_stream()
    r = clf.push(state, frame)              # frame (j,) → FrameResult
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from shared.primitive import Primitive
from shared.recognition import kernels
from shared.recognition.sampling import SamplingSettings
from shared.recognition.tables import load_or_build

MAX_N = 64
_push_frame = kernels.push_frame
_tuple_new = tuple.__new__


class RecognitionInputError(ValueError):
    """A frame the classifier cannot use (NaN/inf or wrong width); the message says which."""


class FrameResult(NamedTuple):
    probability: float  # P(C | X) with equal priors
    log_likelihood_ratio: float  # log P(X | C) − log P(X | C̄), natural log
    decision: bool  # probability > threshold
    phase: float  # estimated normalized time of the newest frame, in [0, 1]
    frames: int  # frames of the stream seen so far (window full once frames >= n)


@dataclass
class BatchResult:
    """Per-frame results of :meth:`Classifier.batch`, arrays of shape (T,)."""

    log_likelihood_ratio: np.ndarray
    probability: np.ndarray
    decision: np.ndarray
    phase: np.ndarray

    def __len__(self) -> int:
        return len(self.probability)


class StreamState:
    """Ring buffer of the last n frames' features for one stream (see kernels module docstring).

    ``buf`` is the one uint64 buffer the kernels see; ``rset`` and ``rf`` are views of it.
    """

    __slots__ = ("buf", "rset", "rf", "n", "j")

    def __init__(self, n: int, j: int, words: int) -> None:
        self.n, self.j = n, j
        rset_shape, rf_shape = kernels.state_shapes(n, j, words)
        self.buf = np.zeros(kernels.state_size(n, j, words), dtype=np.uint64)
        split = int(np.prod(rset_shape))
        self.rset = self.buf[:split].reshape(rset_shape)
        self.rf = self.buf[split:].view(np.float64).reshape(rf_shape)

    @property
    def frames(self) -> int:
        """Frames pushed since creation or the last reset."""
        return int(self.rf[self.n, kernels.M_COUNT])

    def reset(self) -> None:
        self.rf[self.n, :] = 0.0


class Classifier:
    """P(C | X) for the last n frames of a primitive's j DOFs, exactly as §V (see docs/recognition.md)."""

    def __init__(self, primitive: Primitive, *, n: int = 2, epsilon_deg: float = 0.75, threshold: float = 0.5,
                 cache_dir: Path | None = None, **sampling) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_N:
            raise ValueError(f"n must be an integer in [1, {MAX_N}], got {n!r}")
        if not (math.isfinite(epsilon_deg) and 0.0 < epsilon_deg < 180.0):
            raise ValueError(f"epsilon_deg must be in (0, 180), got {epsilon_deg!r}")
        if not (math.isfinite(threshold) and 0.0 <= threshold < 1.0):
            raise ValueError(f"threshold must be in [0, 1), got {threshold!r}")
        if len(primitive.dofs) > kernels.MAX_DOFS:
            raise ValueError(f"{primitive.name} has {len(primitive.dofs)} DOFs; the classifier handles up to {kernels.MAX_DOFS}")
        self.primitive = primitive
        self.n = int(n)
        self.epsilon = math.radians(epsilon_deg)
        self.epsilon_deg = float(epsilon_deg)
        self.threshold = float(threshold)
        self.settings = SamplingSettings.from_kwargs(sampling)
        self.tables, self.tables_loaded = load_or_build(primitive, self.epsilon, self.settings, cache_dir)
        t = self.tables
        self._par, self._tab = t.par, t.tab
        self._j = len(primitive.dofs)
        self._words = self.settings.words

    # ------------------------------------------------------------------------------ info
    @property
    def dofs(self) -> list[str]:
        """The primitive's DOF names: the j columns every frame must have, in this order."""
        return list(self.primitive.dofs)

    @property
    def time_bins(self) -> int:
        return self.settings.time_bins

    @property
    def log_uniform(self) -> float:
        """log P(x ± ε | C̄) for one variable: log(ε / 2π)."""
        return float(self.tables.par[kernels.P_LOG_UNIFORM])

    def table_info(self) -> dict:
        t = self.tables
        return {"build_s": t.build_s, "bytes": t.nbytes, "cells": t.cells, "loaded_from_cache": self.tables_loaded,
                "key": t.key, **self.settings.as_dict()}

    # ----------------------------------------------------------------------------- streams
    def new_stream(self) -> StreamState:
        return StreamState(self.n, self._j, self._words)

    def reset(self, state: StreamState) -> None:
        state.reset()

    def push(self, state: StreamState, frame: np.ndarray) -> FrameResult:
        """Add one frame (j,) radians to the stream; the result for the window ending at it."""
        # Kept lean (benchmarked per call): one compiled call, then one C-level tuple build.
        try:
            status, p, llr, phase, seen = _push_frame(self._par, self._tab, state.buf, frame)
        except TypeError:  # not a contiguous float64 vector: convert (slow path)
            status, p, llr, phase, seen = _push_frame(self._par, self._tab, state.buf, self._as_frame(frame))
        if status:
            self._raise_frame(status, frame)
        return _tuple_new(FrameResult, (p, llr, p > self.threshold, phase, seen))

    def batch(self, frames: np.ndarray, state: StreamState | None = None) -> BatchResult:
        """Results for every frame of a recording (T, j), as if pushed one by one into a fresh
        stream (or into ``state``, which is then advanced)."""
        arr = np.asarray(frames)
        if arr.ndim != 2 or arr.shape[1] != self._j:
            raise RecognitionInputError(
                f"frames must have shape (T, {self._j}) for the DOFs {self.dofs}, got {arr.shape}")
        arr = np.ascontiguousarray(arr, dtype=np.float64)
        bad = ~np.isfinite(arr)
        if bad.any():
            r, d = np.argwhere(bad)[0]
            raise RecognitionInputError(
                f"frame {r} has a non-finite value ({arr[r, d]}) in column {d} ({self.dofs[d]}); "
                f"{int(bad.any(axis=1).sum())} frame(s) affected")
        st = state if state is not None else self.new_stream()
        out = np.empty((arr.shape[0], 3))
        status = kernels.push_frames(self._par, self._tab, st.buf, arr, out)
        if status:
            if status == -2:
                raise ValueError("stream state belongs to a classifier with different n or DOFs")
            raise RecognitionInputError(f"frames rejected by the kernel (status {status})")  # checked above
        prob = out[:, 1].copy()
        return BatchResult(out[:, 0].copy(), prob, prob > self.threshold, out[:, 2].copy())

    # ------------------------------------------------------------------ lookups (for tests)
    def time_set(self, dof: int, x: float) -> np.ndarray:
        """Bool (B,): the time bins where DOF ``dof`` takes x ± ε in the sampled mixture space."""
        out = np.zeros((1, 1, self._words), dtype=np.uint64)
        kernels.time_set(self.tables.par, self.tables.bits, self._dof(dof), float(x), out)
        return unpack_bins(out[0, 0], self.time_bins)

    def log_mass(self, dof: int, x: float, bins: np.ndarray) -> float:
        """log P(x ± ε | C, time in ``bins``) for DOF ``dof`` (bool (B,)); log(ε/2π) if empty."""
        if len(bins) != self.time_bins:
            raise ValueError(f"bins must have {self.time_bins} entries, got {len(bins)}")
        return float(kernels.log_mass_of(self.tables.par, self.tables.prefix, self._dof(dof), float(x),
                                         pack_bins(bins).reshape(1, 1, -1)))

    # ----------------------------------------------------------------------------- helpers
    def _dof(self, dof: int) -> int:
        if not 0 <= int(dof) < self._j:
            raise IndexError(f"DOF index {dof} out of range for {self._j} DOFs")
        return int(dof)

    def _as_frame(self, frame) -> np.ndarray:
        try:
            arr = np.ascontiguousarray(frame, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise RecognitionInputError(f"frame is not a numeric vector: {exc}") from None
        if arr.ndim != 1:
            raise RecognitionInputError(
                f"frame must have shape ({self._j},) for the DOFs {self.dofs}, got {arr.shape}")
        return arr

    def _raise_frame(self, status: int, frame) -> None:
        if status == -2:
            raise ValueError("stream state belongs to a classifier with different n or DOFs")
        if status == -1:
            raise RecognitionInputError(
                f"frame has {np.shape(frame)[0] if np.ndim(frame) else 0} values, expected {self._j} "
                f"for the DOFs {self.dofs}")
        d = status - 1
        raise RecognitionInputError(
            f"frame has a non-finite value ({np.asarray(frame, dtype=np.float64)[d]}) in column {d} ({self.dofs[d]})")


def unpack_bins(words: np.ndarray, nbins: int) -> np.ndarray:
    """uint64 words → bool (nbins,)."""
    return np.unpackbits(np.ascontiguousarray(words, dtype="<u8").view(np.uint8), bitorder="little")[:nbins].astype(bool)


def pack_bins(bins: np.ndarray) -> np.ndarray:
    """bool (B,) with B a multiple of 64 → uint64 words."""
    b = np.asarray(bins, dtype=bool)
    if b.ndim != 1 or b.shape[0] % 64:
        raise ValueError(f"bins must be a bool vector with a multiple of 64 entries, got shape {b.shape}")
    return np.packbits(b, bitorder="little").view("<u8").astype(np.uint64)
