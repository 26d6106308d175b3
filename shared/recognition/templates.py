"""A primitive's mixture space as a linear-Gaussian model: the offline part of the ``tracking`` model.

A variation of a primitive at adverb point a has joint angles ``q(a, φ)`` at normalized time φ
(Verbs-and-Adverbs blending of the exemplars' RBF coefficients, :mod:`shared.primitive`), clipped
into the robot's joint limits (the robot, and a retargeted human, cannot go beyond them). Blending
is linear in the exemplars, so every variation lies in the affine span of the exemplars'
trajectories (up to the clipping): a space of at most N − 1 dimensions for N exemplars.

The mixture space is sampled (mixing points uniform in the exemplars' adverb box, exemplars
included) and summarized by principal components over whole trajectories (all phases and DOFs
at once)::

    q(a, φ) ≈ μ(φ) + Σ_k c_k(a) B_k(φ),     c ~ N(0, diag(λ))   (λ_k: the samples' variances)

so a movement is one coefficient vector c for all its DOFs and its whole duration — exactly linear,
which makes the online filter's per-track regression exact and closed-form. What the components
leave out (clipping, truncation) is kept per phase and DOF as a residual variance. The phase
derivatives μ' and B'_k serve the rate and onset regressors and the speed-dependent tolerance.
A grid of adverb points with their coefficients maps an estimated c back to mixing parameters.

Usage::

    tpl = load_or_build(primitive, limits, TemplateSettings())   # cached in .cache/recognition/
    tpl.table.shape        # (phase_points, dofs, 2K + 3): μ, B_1..K, μ', B'_1..K, residual variance
    tpl.prior_var          # (K,)
    tpl.adverbs_of(c)      # nearest grid point's adverbs (S_all,)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared import rbf
from shared.primitive import Primitive

log = logging.getLogger(__name__)

#: Bump when the layout or the math of the templates changes: old cache files are rebuilt.
TEMPLATE_FORMAT = 2
DEFAULT_CACHE_DIR = Path(__file__).resolve().parents[2] / ".cache" / "recognition"
_DEGENERATE = 1e-9  # an adverb all exemplars share takes no part (as in shared.interpolation)
_FD_STEP = 1e-5  # finite-difference step in phase


@dataclass(frozen=True)
class TemplateSettings:
    """Resolution of the templates (part of the cache key)."""

    phase_points: int = 65  # phase grid 0, 1/64, …, 1 (linear interpolation in between)
    samples: int = 1024  # mixing points sampled, the exemplars' own points included
    components: int = 8  # at most this many principal components (and at most exemplars − 1 + 2)
    grid: int = 21  # adverb grid points per varying adverb, for recovering mixing parameters
    seed: int = 0

    def __post_init__(self) -> None:
        if not 9 <= self.phase_points <= 1025:
            raise ValueError(f"phase_points must be in [9, 1025], got {self.phase_points}")
        if not 16 <= self.samples <= 1 << 16:
            raise ValueError(f"samples must be in [16, 65536], got {self.samples}")
        if not 1 <= self.components <= 16:
            raise ValueError(f"components must be in [1, 16], got {self.components}")
        if not 2 <= self.grid <= 101:
            raise ValueError(f"grid must be in [2, 101], got {self.grid}")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class Templates:
    """The linear-Gaussian mixture space of one primitive (see the module docstring)."""

    primitive: str
    dofs: list[str]
    key: str
    table: np.ndarray  # (G, j, 2K + 3) float64: μ, B_1..K, μ', B'_1..K, residual variance
    prior_var: np.ndarray  # (K,) variance of each coefficient over the adverb box
    grid_adverbs: np.ndarray  # (M, S_all) adverb points of the recovery grid
    grid_coeffs: np.ndarray  # (M, K) their coefficients
    durations: np.ndarray  # (2,) shortest and longest exemplar duration, s
    explained: float = 1.0  # share of the samples' variance the components carry
    build_s: float = 0.0

    @property
    def components(self) -> int:
        return int(self.prior_var.shape[0])

    @property
    def phase_points(self) -> int:
        return int(self.table.shape[0])

    def adverbs_of(self, coeffs: np.ndarray) -> np.ndarray:
        """Mixing parameters of the grid point whose coefficients are nearest to ``coeffs``."""
        d = ((self.grid_coeffs - np.asarray(coeffs)[None, :]) ** 2).sum(axis=1)
        return self.grid_adverbs[int(np.argmin(d))].copy()

    @property
    def nbytes(self) -> int:
        return int(self.table.nbytes + self.grid_coeffs.nbytes + self.grid_adverbs.nbytes)


def cache_key(primitive: Primitive, limits: np.ndarray, settings: TemplateSettings, view=None) -> str:
    blob = json.dumps({"format": TEMPLATE_FORMAT, "primitive": primitive.content_hash,
                       "limits": np.round(np.asarray(limits, dtype=np.float64), 12).tolist(),
                       "settings": settings.as_dict(),
                       "features": None if view is None else [view.arm.side, np.round(view.arm.offsets, 12).tolist(),
                                                            view.arm.kind]},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _box(primitive: Primitive) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pts = primitive.exemplar_adverbs
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = hi - lo
    active = np.flatnonzero(span > _DEGENERATE * max(float(span.max()), 1.0))
    return lo, hi, active


def _trajectories(primitive: Primitive, points: np.ndarray, phases: np.ndarray,
                  limits: np.ndarray, view=None) -> tuple[np.ndarray, np.ndarray]:
    """Clipped angles (M, G, j) and their phase derivatives (zero where clipped) at adverb points;
    with a feature ``view``, the arm features (M, G, F) and theirs instead."""
    k = primitive.rbf_count
    basis = rbf.basis_matrix(phases, k)
    rate = (rbf.basis_matrix(phases + _FD_STEP, k) - rbf.basis_matrix(phases - _FD_STEP, k)) / (2 * _FD_STEP)
    if view is not None:
        return _feature_trajectories(primitive, points, phases, limits, view)
    q = np.empty((len(points), len(phases), len(primitive.dofs)))
    dq = np.empty_like(q)
    for i, a in enumerate(points):
        coeffs, _ = primitive.variation(a)
        raw = basis @ coeffs.T
        q[i] = np.clip(raw, limits[:, 0], limits[:, 1])
        dq[i] = (rate @ coeffs.T) * ((raw > limits[:, 0]) & (raw < limits[:, 1]))
    return q, dq


def _feature_trajectories(primitive: Primitive, points: np.ndarray, phases: np.ndarray, limits: np.ndarray,
                          view, exemplar: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Arm features (M, G, F) of the clipped angles and their phase derivatives (central differences)."""
    k = primitive.rbf_count
    grids = [rbf.basis_matrix(np.clip(phases + s, 0.0, 1.0), k) for s in (0.0, -_FD_STEP, _FD_STEP)]
    step = np.minimum(phases + _FD_STEP, 1.0) - np.maximum(phases - _FD_STEP, 0.0)
    f = np.empty((len(points), len(phases), len(view.arm.names)))
    df = np.empty_like(f)
    for i, a in enumerate(points):
        coeffs = primitive.coefficient_array[exemplar] if exemplar is not None else primitive.variation(a)[0]
        out = [view.arm(np.clip(g @ coeffs.T, limits[:, 0], limits[:, 1])[:, view.order]) for g in grids]
        f[i] = out[0]
        df[i] = (out[2] - out[1]) / step[:, None]
    return f, df


def _leave_one_out_variance(primitive: Primitive, phases: np.ndarray, limits: np.ndarray, view) -> np.ndarray:
    """(G, F) mean squared error of predicting each exemplar's features from the others' mixture
    space (at its adverbs): how far a new performer can be from the mixture space."""
    from shared.interpolation import InterpolationError, OutOfRangeError

    errors = []
    for i in range(len(primitive.exemplars)):
        rest = [e for j, e in enumerate(primitive.exemplars) if j != i]
        if len(rest) < 2:
            continue
        try:
            others = primitive.model_copy(update={"exemplars": rest})
            others.__dict__.pop("interpolator", None)
            others.__dict__.pop("coefficient_array", None)
            others.__dict__.pop("exemplar_adverbs", None)
            others.__dict__.pop("durations", None)
            pred, _ = _feature_trajectories(others, primitive.exemplar_adverbs[i:i + 1], phases, limits, view)
        except (InterpolationError, OutOfRangeError, ValueError):
            continue  # an exemplar outside the others' span (or a duplicate point): not predictable
        own, _ = _feature_trajectories(primitive, primitive.exemplar_adverbs[i:i + 1], phases, limits, view,
                                       exemplar=i)
        errors.append((pred[0] - own[0]) ** 2)
    if not errors:
        return np.zeros((len(phases), len(view.arm.names)))
    return np.mean(errors, axis=0)


def build_templates(primitive: Primitive, limits: np.ndarray, settings: TemplateSettings,
                    view=None) -> Templates:
    """Sample the mixture space, take its principal components, tabulate them (no cache). With a
    feature ``view`` (a primitive performed by people) the space is of arm features, and the
    residual variance also holds the leave-one-exemplar-out error and the features' noise floor."""
    t0 = time.perf_counter()
    limits = np.asarray(limits, dtype=np.float64)
    j = len(primitive.dofs)
    if limits.shape != (j, 2):
        raise ValueError(f"limits must have shape ({j}, 2) for {primitive.name}'s DOFs, got {limits.shape}")
    lo, hi, active = _box(primitive)
    if active.size == 0:
        raise ValueError(f"{primitive.name}: every exemplar has the same adverbs; nothing to interpolate")
    rng = np.random.default_rng(settings.seed)
    exemplars = primitive.exemplar_adverbs
    drawn = rng.uniform(lo, hi, size=(max(settings.samples - len(exemplars), 0), lo.shape[0]))
    points = np.vstack([exemplars, drawn])
    phases = np.linspace(0.0, 1.0, settings.phase_points)
    q, dq = _trajectories(primitive, points, phases, limits, view)
    m = len(points)
    j = q.shape[2]
    flat, dflat = q.reshape(m, -1), dq.reshape(m, -1)
    mean, dmean = flat.mean(axis=0), dflat.mean(axis=0)
    u, s, vt = np.linalg.svd(flat - mean, full_matrices=False)
    total = float((s**2).sum())
    # Components that carry variance (relative to the largest), at most the configured number.
    keep = int(min(settings.components, np.sum(s > 1e-9 * max(float(s[0]), 1e-300))))
    keep = max(keep, 1)
    coeffs = u[:, :keep] * s[:keep]  # (M, K): each sample's coefficients
    comps = vt[:keep]  # (K, G·j), orthonormal
    # Phase derivatives of the components: the least-squares fit of the samples' derivatives.
    dcomps = (coeffs.T @ (dflat - dmean)) / (s[:keep] ** 2)[:, None]
    resid = flat - mean - coeffs @ comps
    resid_var = (resid**2).mean(axis=0)
    g = settings.phase_points
    table = np.empty((g, j, 2 * keep + 3))
    table[:, :, 0] = mean.reshape(g, j)
    table[:, :, 1: 1 + keep] = comps.reshape(keep, g, j).transpose(1, 2, 0)
    table[:, :, keep + 1] = dmean.reshape(g, j)
    table[:, :, keep + 2: 2 * keep + 2] = dcomps.reshape(keep, g, j).transpose(1, 2, 0)
    table[:, :, 2 * keep + 2] = resid_var.reshape(g, j)
    if view is not None:
        table[:, :, 2 * keep + 2] += _leave_one_out_variance(primitive, phases, limits, view)
        table[:, :, 2 * keep + 2] += np.square(view.arm.spec.floor)
    # Recovery grid over the varying adverbs (degenerate ones at their fixed value).
    axes = [np.linspace(lo[a], hi[a], settings.grid) if a in set(active.tolist()) else np.array([lo[a]])
            for a in range(lo.shape[0])]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, lo.shape[0])
    gq, _ = _trajectories(primitive, grid, phases, limits, view)
    grid_coeffs = (gq.reshape(len(grid), -1) - mean) @ comps.T
    dofs = list(primitive.dofs) if view is None else [f"{primitive.name}:{n}" for n in view.arm.names]
    return Templates(primitive=primitive.name, dofs=dofs, key=cache_key(primitive, limits, settings, view),
                     table=np.ascontiguousarray(table), prior_var=(s[:keep] ** 2) / m,
                     grid_adverbs=grid, grid_coeffs=np.ascontiguousarray(grid_coeffs),
                     durations=np.array([primitive.durations.min(), primitive.durations.max()]),
                     explained=float((s[:keep] ** 2).sum() / total) if total > 0 else 1.0,
                     build_s=time.perf_counter() - t0)


def load_or_build(primitive: Primitive, limits: np.ndarray, settings: TemplateSettings = TemplateSettings(),
                  cache_dir: Path | None = None, view=None) -> Templates:
    """Templates from the cache if a valid file exists, else built and saved."""
    cache_dir = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
    key = cache_key(primitive, limits, settings, view)
    path = cache_dir / f"{primitive.name}-templates-{key[:20]}.npz"
    if path.exists():
        try:
            return _load(path, key, primitive)
        except Exception as exc:  # a corrupt or foreign file is rebuilt, never trusted
            log.warning("template cache %s unusable (%s); rebuilding", path, exc)
    tpl = build_templates(primitive, limits, settings, view)
    try:
        _save(path, tpl)
    except OSError as exc:
        log.warning("cannot write template cache %s: %s", path, exc)
    return tpl


def _save(path: Path, tpl: Templates) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps({"key": tpl.key, "primitive": tpl.primitive, "dofs": tpl.dofs, "explained": tpl.explained,
                       "build_s": tpl.build_s})
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, meta=np.array(meta), table=tpl.table, prior_var=tpl.prior_var, grid_adverbs=tpl.grid_adverbs,
                 grid_coeffs=tpl.grid_coeffs, durations=tpl.durations)
    os.replace(tmp, path)


def _load(path: Path, key: str, primitive: Primitive) -> Templates:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta["key"] != key:
            raise ValueError("cache key does not match")
        tpl = Templates(primitive=meta["primitive"], dofs=meta["dofs"], key=key,
                        table=np.ascontiguousarray(z["table"], dtype=np.float64),
                        prior_var=z["prior_var"].astype(np.float64), grid_adverbs=z["grid_adverbs"].astype(np.float64),
                        grid_coeffs=np.ascontiguousarray(z["grid_coeffs"], dtype=np.float64),
                        durations=z["durations"].astype(np.float64), explained=float(meta["explained"]),
                        build_s=float(meta["build_s"]))
    k = tpl.components
    if tpl.table.ndim != 3 or tpl.table.shape[1:] != (len(tpl.dofs), 2 * k + 3) or tpl.grid_coeffs.shape[1] != k:
        raise ValueError("array shapes do not match")
    return tpl
