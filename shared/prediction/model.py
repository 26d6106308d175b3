"""The movements a primitive can make, as a function of (adverbs, start time, duration), and the
least-squares fit of those parameters to observed frames (paper §III: "prediction of future
movement is done by minimizing the error between a reference trajectory and the output of the
interpolation mechanism (with respect to the mixture parameters)").

A movement of primitive C started at t₀ with duration D and adverbs p is, at stream time t,
``Primitive.trajectory(p, clip((t − t₀)/D, 0, 1))`` — the interpolator's output, time-scaled; frames
before t₀ sit at the start posture and frames after t₀ + D at the end posture. Adverb axes the
exemplars do not span (the strike depth of the authored primitives) are *depth* axes: when a robot
model and the rest posture are given they move the end posture along the effector's damped
pseudo-inverse Jacobian, ramped in by the minimum-jerk profile — the controller's IK refinement of
a target request, to first order (see :mod:`shared.prediction.kernels`). Optionally (off by default)
a per-DOF *end offset*, ramped in the same way, takes up what else moves the end away from the
plan (the rest of the IK correction, contact, tracking); a prior keeps it small while little of
the movement has been seen.

Usage::

    model = MovementModel(Primitive.load("models/primitives/jab.json"), robot=Robot.load(), rest=q_guard)
    fit = model.initial_fit(times, frames, onset=t_on)          # coarse search + LM, a new movement
    fit = model.refine(times, frames, fit)                      # warm start, a few LM steps
    model.angles(fit, np.array([fit.end_time]))                 # (1, j) predicted end posture
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared import rbf
from shared.interpolation import DEFAULT_MAX_EXTRAPOLATION
from shared.prediction import kernels
from shared.primitive import Primitive

AXES = "xyz"
#: Damping of the pseudo-inverse of a depth direction, as the controller's IK step (regularization + damping).
DEPTH_DAMPING = 2e-4


class PredictionError(ValueError):
    """Input the movement fit cannot use (shapes, non-finite values); the message says which."""


@dataclass(frozen=True)
class FitSettings:
    """Iteration budgets and priors of the movement fit."""

    init_iterations: int = 20  # LM steps from each of the best initial candidates
    init_candidates: int = 3  # candidates of the coarse search that are refined
    iterations: int = 2  # LM steps per warm-started update
    max_frames: int = 28  # frames in one fit (older ones are thinned evenly beyond this)
    min_duration_s: float = 0.1
    max_duration_s: float = 3.0
    duration_factors: tuple[float, ...] = (0.6, 0.8, 1.0, 1.25, 1.6, 2.0)  # × the interpolated duration
    onset_phases: tuple[float, ...] = (0.05, 0.12, 0.2)  # phase the movement had reached at its onset
    duration_prior: float = 0.02  # rad-equivalent weight of (D − D(p)) per second (weak: D is free)
    adverb_prior: float = 0.01  # weight of (p − box centre) per adverb unit (weak)
    adverb_margin: float = 0.1  # adverbs may leave the file's range by this fraction of its span
    start_margin_rad: float = 0.05  # a movement may begin this much further from the start posture than the precondition allows
    adverb_body_tolerance_m: float = 0.05  # exemplar adverbs further than this from FK of their end angles: another body
    damping: float = 1e-3  # initial Levenberg–Marquardt damping
    end_offset: bool = False  # also fit a per-DOF end offset (ramped by s(φ)): deviations of the plan's end
    offset_prior: float = 2.0  # weight of the end offset per rad: ~ a prior of 2° against a few frames
    max_offset_rad: float = 0.5

    def __post_init__(self) -> None:
        if not (0 < self.min_duration_s < self.max_duration_s):
            raise ValueError("need 0 < min_duration_s < max_duration_s")
        if self.max_frames < 4 or self.iterations < 0 or self.init_iterations < 1 or self.init_candidates < 1:
            raise ValueError("max_frames ≥ 4, iterations ≥ 0, init_iterations ≥ 1 and init_candidates ≥ 1")


@dataclass(frozen=True)
class MovementFit:
    """Fitted parameters of one movement: adverbs (S,), start (stream time, s), duration (s)."""

    params: np.ndarray
    start: float
    duration: float
    rms_rad: float  # RMS residual over the fitted frames and DOFs
    iterations: int
    frames: int
    offset: np.ndarray | None = None  # end offset (j,) rad, when the model fits one

    @property
    def end_time(self) -> float:
        return self.start + self.duration

    def phase(self, t: float) -> float:
        return float(min(1.0, max(0.0, (t - self.start) / self.duration)))

    @property
    def theta(self) -> np.ndarray:
        parts = [self.params, [self.start, self.duration]]
        if self.offset is not None:
            parts.append(self.offset)
        return np.concatenate(parts)


class MovementModel:
    """One primitive's movement family and its fit; see the module docstring. The robot model is
    only used at construction; a fit writes a scratch buffer, so use one instance per thread."""

    def __init__(self, primitive: Primitive, *, robot=None, rest: np.ndarray | None = None,
                 settings: FitSettings = FitSettings()) -> None:
        self.primitive = primitive
        self.name = primitive.name
        self.dofs = tuple(primitive.dofs)
        self.settings = settings
        interp = primitive.interpolator
        self._blob = interp.kernel_data
        self._coeffs = np.ascontiguousarray(primitive.coefficient_array)
        n, j, k = self._coeffs.shape
        s = len(primitive.adverbs)
        self._centers = rbf.rbf_centers(k)
        self._inv_sigma = 1.0 / rbf.rbf_width(k)
        active = interp.active
        kinds = np.where(active, kernels.KIND_INTERPOLATED, kernels.KIND_FIXED).astype(np.int64)
        corr = np.zeros((n, s, j))
        if robot is not None and rest is not None and primitive.effector is not None:
            corr, kinds = self._depth_directions(primitive, robot, np.asarray(rest, dtype=np.float64), kinds, corr)
        self._kinds = np.ascontiguousarray(kinds)
        self._corr = np.ascontiguousarray(corr)
        self._base = np.ascontiguousarray(interp.lower.copy())
        self.depth_axes = tuple(primitive.adverb_names[a] for a in range(s) if kinds[a] == kernels.KIND_DEPTH)
        # Bounds: the file's adverb range widened a little, but never beyond what the interpolator takes.
        ranges = primitive.adverb_ranges
        span = ranges[:, 1] - ranges[:, 0]
        lo = ranges[:, 0] - settings.adverb_margin * span
        hi = ranges[:, 1] + settings.adverb_margin * span
        largest = float((interp.upper - interp.lower).max())
        reach = np.where(active, interp.upper - interp.lower, largest) * DEFAULT_MAX_EXTRAPOLATION * 0.999
        lo = np.maximum(lo, interp.lower - reach)
        hi = np.minimum(hi, np.where(active, interp.upper, interp.lower) + reach)
        fixed = kinds == kernels.KIND_FIXED
        lo[fixed] = hi[fixed] = interp.lower[fixed]
        self.adverb_lo, self.adverb_hi = lo, hi
        self.centre = np.where(fixed, interp.lower, 0.5 * (lo + hi))
        # Every exemplar starts at the precondition posture (§IV-B): a movement of this primitive can
        # only begin near it. The tolerance covers the exemplars' own spread of start postures.
        starts = np.array([primitive.exemplar_trajectory(i, np.array([0.0]))[0] for i in range(n)])
        self.start_posture = starts.mean(axis=0)
        spread = float(np.abs(starts - self.start_posture).max())
        self.start_tolerance_rad = max(primitive.precondition.tolerance_rad, spread) + settings.start_margin_rad
        # Where the effector ends: forward kinematics of the predicted end angles, unless the
        # exemplars' adverbs (their measured end positions) disagree with FK of their own end angles
        # on the rest posture — a primitive fitted on another body (the human punch: the human's
        # trunk turned ~25° into it, which its arm-only DOFs do not hold): then its fitted target
        # adverbs are the better end position.
        self.adverb_end_mismatch_m = 0.0
        if robot is not None and rest is not None and primitive.effector is not None and \
                primitive.adverb_names == ["target_x", "target_y", "target_z"]:
            index = robot.dof_indices(primitive.dofs)
            mismatch = []
            for i, ex in enumerate(primitive.exemplars):
                q = np.asarray(rest, dtype=np.float64).copy()
                q[index] = primitive.exemplar_trajectory(i, np.array([1.0]))[0]
                mismatch.append(float(np.linalg.norm(robot.site_position(primitive.effector, q) - ex.adverbs)))
            self.adverb_end_mismatch_m = max(mismatch)
        self.end_from_adverbs = self.adverb_end_mismatch_m > settings.adverb_body_tolerance_m
        free = [a for a in range(s) if kinds[a] != kernels.KIND_FIXED] + [s, s + 1]
        self._offsets = j if settings.end_offset else 0
        free += list(range(s + 2, s + 2 + self._offsets))
        self._free = np.array(free, dtype=np.int64)
        self._s, self._j = s, j
        # Scratch arrays of a fit: bounds and priors (the start's bounds and the duration's prior
        # mean change per fit), the interpolator's point and output, the kernel's statistics.
        st = settings
        off = np.full(self._offsets, st.max_offset_rad)
        self._lo = np.concatenate([lo, [0.0, st.min_duration_s], -off])
        self._hi = np.concatenate([hi, [0.0, st.max_duration_s], off])
        self._mu = np.concatenate([self.centre, [0.0, 0.0], np.zeros(self._offsets)])
        self._weight = np.concatenate([np.full(s, st.adverb_prior), [0.0, st.duration_prior],
                                       np.full(self._offsets, st.offset_prior)])
        self._interpolated = kinds == kernels.KIND_INTERPOLATED
        self._point = self._base.copy()
        self._blend_out = np.empty(interp.value_count)
        self._thinning: dict[int, np.ndarray] = {}
        self._stats = np.zeros(kernels.STATS)

    # ------------------------------------------------------------------ construction helpers
    @staticmethod
    def _depth_directions(primitive, robot, rest, kinds, corr):
        """Per exemplar, the joint direction moving the effector one metre along each unspanned
        target axis: the damped pseudo-inverse of the effector Jacobian at the exemplar's end
        posture (the first step of the controller's IK refinement). It misses what the 5-step
        refinement adds across the other axes (measured in docs/prediction.md); the controller's
        own refinement per exemplar (forward and back) was tried and was no better overall."""
        if rest.shape != (len(robot.dof_names),):
            raise PredictionError(f"rest posture must have shape ({len(robot.dof_names)},), got {rest.shape}")
        index = robot.dof_indices(primitive.dofs)
        kinds = kinds.copy()
        for a, name in enumerate(primitive.adverb_names):
            if kinds[a] != kernels.KIND_FIXED or not (name.startswith("target_") and name[-1] in AXES):
                continue
            axis = np.zeros(3)
            axis[AXES.index(name[-1])] = 1.0
            for i in range(len(primitive.exemplars)):
                q = rest.copy()
                q[index] = primitive.exemplar_trajectory(i, np.array([1.0]))[0]
                jac = robot.site_jacobian(primitive.effector, q)[:, index]
                corr[i, a] = jac.T @ np.linalg.solve(jac @ jac.T + DEPTH_DAMPING * np.eye(3), axis)
            kinds[a] = kernels.KIND_DEPTH
        return corr, kinds

    # ------------------------------------------------------------------ evaluation
    def starts_near(self, q: np.ndarray) -> bool:
        """Whether angles q (j,) are close enough to the start posture for a movement to begin there."""
        return float(np.max(np.abs(np.asarray(q) - self.start_posture))) <= self.start_tolerance_rad

    def interpolated_duration(self, params: np.ndarray) -> float:
        """The exemplars' duration blended at the interpolated axes of ``params`` (s)."""
        p = self._point
        np.copyto(p, params, where=self._interpolated)
        return float(self.primitive.interpolator(p, self._blend_out)[-1])

    def angles(self, fit: MovementFit, times: np.ndarray) -> np.ndarray:
        """Model angles (len(times), j) of the fitted movement at stream times (rad)."""
        times = np.ascontiguousarray(times, dtype=np.float64)
        out = np.empty((times.shape[0], self._j))
        status = kernels.trajectory(self._blob, self._coeffs, self._corr, self._kinds, self._base, self._centers,
                                    self._inv_sigma, np.ascontiguousarray(fit.theta), times, out)
        if status:
            raise PredictionError(f"{self.name}: adverbs {fit.params.tolist()} cannot be interpolated (status {status})")
        return out

    # ------------------------------------------------------------------ fitting
    def _inputs(self, times: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        times = np.asarray(times, dtype=np.float64)
        frames = np.asarray(frames, dtype=np.float64)
        if times.ndim != 1 or frames.shape != (times.shape[0], self._j):
            raise PredictionError(f"{self.name}: need times (m,) and frames (m, {self._j}) in the order "
                                  f"{list(self.dofs[:3])}…, got {times.shape} and {frames.shape}")
        m = times.shape[0]
        if m < 2:
            raise PredictionError(f"{self.name}: need at least 2 frames to fit a movement, got {m}")
        # one reduction each instead of isfinite().all(): any NaN/inf makes the sum non-finite
        if not (math.isfinite(times.sum()) and math.isfinite(frames.sum())):
            raise PredictionError(f"{self.name}: non-finite times or angles")
        if m > self.settings.max_frames:  # thin evenly, keeping the first and the newest frame
            keep = self._thinning.get(m)
            if keep is None:
                keep = self._thinning[m] = np.unique(np.round(np.linspace(0, m - 1, self.settings.max_frames))
                                                     .astype(np.intp))
            return times[keep], frames[keep]  # fancy indexing: already contiguous copies
        return np.ascontiguousarray(times), np.ascontiguousarray(frames)

    def _run(self, times, frames, theta: np.ndarray, iterations: int) -> MovementFit:
        s = self._s
        lo, hi, mu = self._lo, self._hi, self._mu  # scratch: the constant parts were filled at construction
        lo[s] = times[0] - self.settings.max_duration_s
        hi[s] = times[-1]
        theta = np.minimum(np.maximum(theta, lo), hi)
        mu[s + 1] = self.interpolated_duration(theta[:s])
        status = kernels.fit(self._blob, self._coeffs, self._corr, self._kinds, self._base, self._centers,
                             self._inv_sigma, times, frames, theta, self._free, lo, hi, mu, self._weight,
                             iterations, self.settings.damping, self._stats)
        if status:
            raise PredictionError(f"{self.name}: the fit left the interpolator's range (status {status})")
        stats = self._stats
        return MovementFit(theta[:s].copy(), float(theta[s]), float(theta[s + 1]), float(stats[kernels.S_RMS]),
                           int(stats[kernels.S_ITERATIONS]), int(stats[kernels.S_FRAMES]),
                           theta[s + 2:].copy() if self._offsets else None)

    def refine(self, times: np.ndarray, frames: np.ndarray, previous: MovementFit,
               iterations: int | None = None) -> MovementFit:
        """A few LM steps from the previous fit (the warm start of an update)."""
        times, frames = self._inputs(times, frames)
        return self._run(times, frames, previous.theta, self.settings.iterations if iterations is None else iterations)

    def candidates(self, onset: float, seed: np.ndarray | None = None) -> np.ndarray:
        """Initial θ rows: every exemplar's adverbs (and the box centre, and a seed) × durations
        around each one's own × starts a little before the onset."""
        st = self.settings
        points = [np.where(self._kinds == kernels.KIND_FIXED, self._base, ex) for ex in self.primitive.exemplar_adverbs]
        points.append(self.centre)
        if seed is not None:
            points.append(np.clip(np.asarray(seed, dtype=np.float64), self.adverb_lo, self.adverb_hi))
        rows = []
        for p in points:
            p = np.clip(p, self.adverb_lo, self.adverb_hi)
            d_ref = self.interpolated_duration(p)
            for factor in st.duration_factors:
                d = float(np.clip(d_ref * factor, st.min_duration_s, st.max_duration_s))
                for phase in st.onset_phases:
                    rows.append(np.concatenate([p, [onset - phase * d, d], np.zeros(self._offsets)]))
        return np.ascontiguousarray(np.array(rows))

    def initial_fit(self, times: np.ndarray, frames: np.ndarray, onset: float,
                    seed: np.ndarray | None = None, current: MovementFit | None = None) -> MovementFit:
        """Fit a movement first seen moving at ``onset``: coarse search over :meth:`candidates`,
        then LM from the best few; ``seed`` (e.g. a recognizer's mixing estimate) joins the search,
        and so does ``current`` (a restart of a fit that went astray keeps it if nothing is better)."""
        times, frames = self._inputs(times, frames)
        rows = self.candidates(onset, seed)
        if current is not None:
            rows = np.vstack([rows, current.theta[None, :]])
        cost = np.empty(rows.shape[0])
        kernels.costs(self._blob, self._coeffs, self._corr, self._kinds, self._base, self._centers, self._inv_sigma,
                      times, frames, rows, cost)
        best: MovementFit | None = None
        for r in np.argsort(cost)[: self.settings.init_candidates]:
            if not np.isfinite(cost[r]):
                continue
            fit = self._run(times, frames, rows[r], self.settings.init_iterations)
            if best is None or fit.rms_rad < best.rms_rad:
                best = fit
        if best is None:
            raise PredictionError(f"{self.name}: no initial candidate could be evaluated")
        return best
