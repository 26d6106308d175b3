"""Sampling the mixture space of a primitive (§V-A): the raw material of the recognition tables.

A sample is one variation of the primitive (a point in its adverb space, i.e. a set of mixing
parameters) evaluated at one normalized time. Mixing parameters are drawn **uniformly in the
box spanned by the exemplars' adverbs** (per adverb, [min, max] over the exemplars; an adverb all
exemplars share stays fixed), with a seeded RNG; the exemplars' own points are always included,
so the exemplars themselves lie in the sampled space. Times are the midpoints of
``time_bins × samples_per_bin`` equal slices of [0, 1], so every time bin holds the same number
of samples (``mix_samples × samples_per_bin``).

Usage::

    settings = SamplingSettings(mix_samples=512, seed=0)
    adverbs, t, values = sample_mixture_space(primitive, settings)  # (M, S), (Ts,), (M, Ts, dofs)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from shared import rbf
from shared.primitive import Primitive


@dataclass(frozen=True)
class SamplingSettings:
    """How densely the mixture space is sampled and the tables discretized (part of the cache key)."""

    mix_samples: int = 512  # mixing-parameter points, exemplars included
    time_bins: int = 128  # time-set resolution: bins of width 1/time_bins, a multiple of 64
    samples_per_bin: int = 4  # time samples per bin and mixing point
    cells_per_epsilon: int = 4  # value-histogram cells per ε (cell width ε / cells_per_epsilon)
    seed: int = 0  # RNG seed of the mixing-parameter draw

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"sampling setting {f.name} must be an integer, got {v!r}")
        if self.mix_samples < 2:
            raise ValueError(f"mix_samples must be >= 2, got {self.mix_samples}")
        if self.time_bins < 64 or self.time_bins % 64 or self.time_bins > 1024:
            raise ValueError(f"time_bins must be a multiple of 64 in [64, 1024], got {self.time_bins}")
        if not 1 <= self.samples_per_bin <= 64:
            raise ValueError(f"samples_per_bin must be in [1, 64], got {self.samples_per_bin}")
        if not 1 <= self.cells_per_epsilon <= 64:
            raise ValueError(f"cells_per_epsilon must be in [1, 64], got {self.cells_per_epsilon}")

    @classmethod
    def from_kwargs(cls, kwargs: dict) -> SamplingSettings:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise TypeError(f"unknown sampling setting(s) {unknown}; known: {sorted(names)}")
        return cls(**kwargs)

    @property
    def words(self) -> int:
        return self.time_bins // 64

    @property
    def time_samples(self) -> int:
        return self.time_bins * self.samples_per_bin

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def mixing_points(primitive: Primitive, settings: SamplingSettings) -> np.ndarray:
    """(M, S) mixing parameters: the exemplars' points, then uniform draws in their bounding box."""
    exemplars = primitive.exemplar_adverbs
    m = settings.mix_samples
    if m < len(exemplars):
        raise ValueError(f"mix_samples ({m}) must be at least the number of exemplars ({len(exemplars)})")
    lower, upper = exemplars.min(axis=0), exemplars.max(axis=0)
    rng = np.random.default_rng(settings.seed)
    drawn = rng.uniform(lower, upper, size=(m - len(exemplars), exemplars.shape[1]))
    return np.vstack([exemplars, drawn])


def sample_times(settings: SamplingSettings) -> np.ndarray:
    """(Ts,) normalized sample times: midpoints of Ts equal slices of [0, 1]; bin = index // samples_per_bin."""
    ts = settings.time_samples
    return (np.arange(ts, dtype=np.float64) + 0.5) / ts


def sample_mixture_space(primitive: Primitive, settings: SamplingSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mixing points (M, S), times (Ts,) and joint angles (M, Ts, dofs) of the sampled mixture space.

    Each row is ``primitive.trajectory(point, t)``; the RBF basis is built once and reused.
    """
    points = mixing_points(primitive, settings)
    t = sample_times(settings)
    basis = rbf.basis_matrix(t, primitive.rbf_count)  # (Ts, k), same as rbf.evaluate
    values = np.empty((len(points), len(t), len(primitive.dofs)))
    for i, p in enumerate(points):
        coeffs, _ = primitive.variation(p)
        np.matmul(basis, coeffs.T, out=values[i])
    return points, t, values
