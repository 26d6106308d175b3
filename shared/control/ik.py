"""Damped least-squares inverse kinematics over a subset of DOFs, against site Jacobians.

Minimizes f(q) = Σᵢ wᵢ‖pᵢ(q) − targetᵢ‖² + λ Σ_d w_d (q_d − q_ref,d)² over the chosen DOFs with
Levenberg–Marquardt steps: each solves the small damped normal equations (H + μI) s = g
(Cholesky, never an explicit inverse), is clipped to the joint limits, and is kept only if it
lowers f. A step that does not is rejected and μ raised (×2, ×4, ×8, … in a row); an accepted
one lowers μ by its gain ratio (actual over predicted decrease, Nielsen's update), down to
``min_damping``. So f never increases, and the answer does not depend on where an oscillation
happened to be when the iteration cap struck. The regularization toward ``q_ref`` is what picks
a natural posture among Ares's redundant solutions (the paper's point in §IV).

It stops when the effector is within ``tol_m`` (if given), or on relative progress: an accepted
least-damped step lowers f by at most ``ftol``·f, or the next step moves no DOF by more than
``xtol``·(1 + |q_d|) (every longer one having been rejected). ``IKResult.converged`` says whether
one of these happened before ``iterations`` linearizations (Jacobian evaluations; a rejected
trial costs one FK) ran out. At run time a capped solve is normal (the controller allows 8);
offline authoring treats it as an error.

The arithmetic is CPU-independent: sums of products go through the fixed-order loops below
(numba, no fast-math, so no reassociation or fused multiply-add), not through BLAS/LAPACK, whose
kernels round differently on CPUs with and without AVX-512. That matters for authoring: its
keyframe solves crawl for hundreds of steps along directions that only the weak regularization
determines (the clearance term's curvature is not in the Gauss–Newton model), so where they
stop on relative progress depends on every rounding on the way. Measured with BLAS arithmetic:
the 72 keyframes came out up to 7.2e-6 rad apart on the two code paths (32 by more than 1e-8);
with the loops below they are bitwise equal (MuJoCo's kinematics are the same compiled code
on every CPU).

Usage::

    result = solve_ik(robot, q_start, dofs_index, [Task("l_fist", target)], q_ref=q_start)
    result.q, result.error_m, result.converged
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numba
import numpy as np


class Kinematics(Protocol):
    """What IK needs from the robot model (shared.robot.Robot provides it)."""

    def site_position(self, site: str, q: np.ndarray) -> np.ndarray: ...

    def site_jacobian(self, site: str, q: np.ndarray) -> np.ndarray: ...


ExtraResiduals = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
#: Why a solve stopped: ``reached`` (effector within tol_m), ``stationary`` (relative progress
#: below ftol/xtol: a local minimum to that precision), ``cap`` (iterations ran out first).
Status = Literal["reached", "stationary", "cap"]


@dataclass(frozen=True)
class Task:
    """Put ``site`` at ``target`` (world frame, m) with weight ``weight``; ``axes`` masks x, y, z."""

    site: str
    target: np.ndarray
    weight: float = 1.0
    axes: tuple[bool, bool, bool] = (True, True, True)


@dataclass
class IKResult:
    q: np.ndarray
    error_m: float  # position error of the first task (the effector) at the end
    errors_m: list[float]
    iterations: int  # linearizations (Jacobian evaluations); a rejected trial costs one FK only
    converged: bool  # stopped by tol_m or relative progress, not by the iteration cap
    status: Status
    objective: float  # f(q) at the returned q
    rejected: int  # trial steps that did not lower f and were undone


def solve_ik(kin: Kinematics, q0: np.ndarray, index: Sequence[int] | np.ndarray, tasks: Sequence[Task], *,
             q_ref: np.ndarray | None = None, regularization: float = 1e-3,
             ref_weights: np.ndarray | None = None, limits: np.ndarray | None = None,
             iterations: int = 60, tol_m: float | None = 1e-5, damping: float = 1e-4,
             min_damping: float | None = None, ftol: float = 1e-12, xtol: float = 1e-10,
             max_step_rad: float = 0.3, extra: ExtraResiduals | None = None) -> IKResult:
    """Solve IK for ``tasks`` moving only the DOFs ``index``; see the module docstring.

    ``damping`` is the first step's μ and, unless ``min_damping`` is given, also its floor.
    ``tol_m=None`` stops on relative progress only (for goals the effector cannot reach exactly
    because other terms pull against it). ``extra(q) -> (r, J)`` adds weighted residual rows (m,)
    with Jacobians (m, n_dofs), e.g. the clearance between the arms and the body (see
    :class:`ClearanceResiduals`).
    """
    q = np.array(q0, dtype=np.float64)
    index = np.asarray(index, dtype=np.intp)
    if not tasks:
        raise ValueError("need at least one task")
    n = index.size
    ref = q.copy() if q_ref is None else np.asarray(q_ref, dtype=np.float64)
    if ref.shape != q.shape:
        raise ValueError(f"q_ref shape {ref.shape} does not match q {q.shape}")
    w_ref = np.ones(n) if ref_weights is None else np.asarray(ref_weights, dtype=np.float64)
    if w_ref.shape != (n,):
        raise ValueError(f"ref_weights must have shape ({n},)")
    floor = damping if min_damping is None else min_damping
    if iterations < 0 or not 0 < floor <= damping:
        raise ValueError(f"need iterations >= 0 and 0 < min_damping <= damping, got {iterations}, {floor}, {damping}")
    has_limits = limits is not None
    if has_limits:
        limits = np.asarray(limits, dtype=np.float64)
        lo, hi = limits[index, 0].copy(), limits[index, 1].copy()
        # Start inside the limits (an interpolated posture may lie a little outside): f is
        # compared between feasible points only, else the clip alone could make every step "worse".
        q[index] = np.clip(q[index], lo, hi)
    else:
        lo = hi = np.zeros(n)
    reg = regularization * w_ref

    def residuals(qv: np.ndarray) -> _Point:
        rows, errs = [], []
        for task in tasks:
            axes = np.asarray(task.axes, dtype=bool)
            r = (np.asarray(task.target, dtype=np.float64) - kin.site_position(task.site, qv))[axes]
            errs.append(float(np.sqrt(_dot(r, r))))
            rows.append(np.sqrt(task.weight) * r)
        j_extra = None
        if extra is not None:
            r_x, j_x = extra(qv)
            if r_x.size:
                rows.append(r_x)
                j_extra = j_x[:, index]
        r_all = np.ascontiguousarray(np.concatenate(rows))
        dq = (ref - qv)[index]
        return _Point(qv, r_all, errs, _dot(r_all, r_all) + _dot(reg, dq * dq), j_extra)

    def linearize(point: _Point) -> tuple[np.ndarray, np.ndarray]:
        """H ≈ ½∇²f (Gauss–Newton) and g = −½∇f at a point."""
        jacs = [np.sqrt(t.weight) * np.asarray(kin.site_jacobian(t.site, point.q))[np.asarray(t.axes, dtype=bool)][:, index]
                for t in tasks]
        if point.j_extra is not None:
            jacs.append(point.j_extra)
        return _normal_equations(np.ascontiguousarray(np.vstack(jacs)), point.r, reg, (ref - point.q)[index])

    def propose(point: _Point, H: np.ndarray, g: np.ndarray, mu: float) -> tuple[_Point, np.ndarray] | None:
        """The damped step from a point, evaluated; None if it is negligible (xtol)."""
        qi = point.q[index]
        step = _damped_step(H, g, mu, qi, lo, hi, has_limits)
        biggest = float(np.max(np.abs(step))) if n else 0.0
        if biggest > max_step_rad:
            step *= max_step_rad / biggest
        q_new = point.q.copy()
        q_new[index] = np.clip(qi + step, lo, hi) if has_limits else qi + step
        moved = q_new[index] - qi
        if not np.any(np.abs(moved) > xtol * (1.0 + np.abs(qi))):
            return None
        return residuals(q_new), moved

    current = residuals(q)
    mu, grow = damping, 2.0
    status: Status = "reached" if tol_m is not None and current.errors[0] < tol_m else "cap"
    linearizations = rejected = 0
    while status == "cap" and linearizations < iterations:
        H, g = linearize(current)
        linearizations += 1
        while True:
            proposal = propose(current, H, g, mu)
            if proposal is None:
                # Negligible step: the least-damped one is tiny (a constrained minimum), or every
                # longer one was rejected (no lower f within xtol): a local minimum to that precision.
                status = "stationary"
                break
            trial, moved = proposal
            if trial.f < current.f:
                break
            rejected += 1  # no better: undo, damp more (faster each time in a row), retry
            mu *= grow
            grow *= 2.0
        if status != "cap":
            break
        predicted = 2.0 * _dot(moved, g) - _quadratic(H, moved)
        gain = (current.f - trial.f) / predicted if predicted > 0 else 0.0
        progress = (current.f - trial.f) / current.f if current.f > 0 else 0.0
        least_damped = mu <= floor
        current = trial
        # where the linear model was poor (a contact the step ran into), μ stays up
        c = 2.0 * min(gain, 1.0) - 1.0
        mu = max(mu * max(1.0 / 3.0, 1.0 - c * c * c), floor)
        grow = 2.0
        if tol_m is not None and current.errors[0] < tol_m:
            status = "reached"
        elif progress <= ftol and least_damped:
            status = "stationary"
    return IKResult(q=current.q, error_m=current.errors[0], errors_m=current.errors, iterations=linearizations,
                    converged=status != "cap", status=status, objective=current.f, rejected=rejected)


@dataclass
class _Point:
    """One evaluated joint vector: residual rows, task errors (m), objective, extra rows' Jacobian."""

    q: np.ndarray
    r: np.ndarray
    errors: list[float]
    f: float
    j_extra: np.ndarray | None


# ---------------------------------------------------------------- fixed-order arithmetic (numba)
@numba.njit(cache=True)
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    total = 0.0
    for i in range(a.shape[0]):
        total += a[i] * b[i]
    return total


@numba.njit(cache=True)
def _quadratic(H: np.ndarray, x: np.ndarray) -> float:
    """xᵀ H x."""
    total = 0.0
    for i in range(x.shape[0]):
        row = 0.0
        for j in range(x.shape[0]):
            row += H[i, j] * x[j]
        total += x[i] * row
    return total


@numba.njit(cache=True)
def _normal_equations(J: np.ndarray, r: np.ndarray, reg: np.ndarray,
                      dq_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """H = JᵀJ + diag(reg), g = Jᵀr + reg·dq_ref (half the Gauss–Newton Hessian, minus half ∇f)."""
    m, n = J.shape
    H = np.zeros((n, n))
    g = np.zeros(n)
    for i in range(n):
        for j in range(i, n):
            total = 0.0
            for k in range(m):
                total += J[k, i] * J[k, j]
            H[i, j] = total
            H[j, i] = total
        total = 0.0
        for k in range(m):
            total += J[k, i] * r[k]
        g[i] = total + reg[i] * dq_ref[i]
        H[i, i] += reg[i]
    return H, g


@numba.njit(cache=True)
def _cholesky_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b for symmetric positive definite A (here H + μI, μ > 0)."""
    n = b.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        total = A[j, j]
        for k in range(j):
            total -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(total)
        for i in range(j + 1, n):
            total = A[i, j]
            for k in range(j):
                total -= L[i, k] * L[j, k]
            L[i, j] = total / L[j, j]
    y = np.empty(n)
    for i in range(n):
        total = b[i]
        for k in range(i):
            total -= L[i, k] * y[k]
        y[i] = total / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        total = y[i]
        for k in range(i + 1, n):
            total -= L[k, i] * x[k]
        x[i] = total / L[i, i]
    return x


@numba.njit(cache=True)
def _damped_step(H: np.ndarray, g: np.ndarray, mu: float, qi: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray, has_limits: bool) -> np.ndarray:
    """The Levenberg–Marquardt step (H + μI) s = g, honouring the joint limits.

    Active set: a DOF at a limit whose step pushes outward is frozen and the step re-solved, so
    clipping does not silently cancel part of a coupled step (which stalls plain LM).
    """
    n = g.shape[0]
    free = np.ones(n, dtype=np.bool_)
    step = np.zeros(n)
    for _ in range(n + 1):
        idx = np.nonzero(free)[0]
        step[:] = 0.0
        if idx.size:
            A = np.empty((idx.size, idx.size))
            b = np.empty(idx.size)
            for a in range(idx.size):
                b[a] = g[idx[a]]
                for c in range(idx.size):
                    A[a, c] = H[idx[a], idx[c]]
                A[a, a] += mu
            x = _cholesky_solve(A, b)
            for a in range(idx.size):
                step[idx[a]] = x[a]
        if not has_limits:
            break
        blocked = False
        for d in range(n):
            if free[d] and ((qi[d] <= lo[d] + 1e-9 and step[d] < 0) or (qi[d] >= hi[d] - 1e-9 and step[d] > 0)):
                free[d] = False
                blocked = True
        if not blocked:
            break
    return step


class ClearanceResiduals:
    """Soft clearance between chosen geoms (e.g. the arms) and everything they may collide with.

    Every candidate pair (MuJoCo's own collision filter: contype/conaffinity, not the same or a
    parent body) closer than ``margin_m`` gives one residual ``weight·(margin − dist)``, with
    dist the pair's signed distance from ``mujoco.mj_geomDistance`` and its Jacobian the unit
    normal times the relative Jacobian of the two nearest points, so IK pushes limbs out of
    (and keeps them a little away from) the body. One distance per pair, not the contacts of
    the collision pipeline: those come and go with the number of box–box contact points (the
    torso is 24 stacked boxes) and the pipeline even missed a fingers–fingers pair 7 mm apart
    that it reported 1e-9 rad later, so the objective jumped and IK stalled at the cliff (a
    shield keyframe 12.7 cm off its target). Pairs whose bounding spheres are further apart than
    the margin are skipped exactly (their surfaces are too). Works on its own MjData; needs
    ``robot.model``, ``robot.qpos_index`` and ``robot.qvel_index`` (shared.robot.Robot has them).
    """

    def __init__(self, robot, geoms: Sequence[int], margin_m: float = 0.02, weight: float = 10.0) -> None:
        import mujoco

        self._mj = mujoco
        self.model = m = robot.model
        self.data = mujoco.MjData(m)
        self.qpos_index, self.qvel_index = robot.qpos_index, robot.qvel_index
        self.geoms = np.asarray(geoms, dtype=np.intp)
        self.margin = float(margin_m)
        self.weight = float(weight)
        self.pairs = self._candidate_pairs(m, [int(g) for g in self.geoms])
        self._fromto = np.zeros(6)
        self._jp1 = np.zeros((3, m.nv))
        self._jp2 = np.zeros((3, m.nv))

    @staticmethod
    def _candidate_pairs(m, chosen: list[int]) -> np.ndarray:
        """(P, 2) geom pairs MuJoCo's collision filter lets collide, each with a chosen geom."""
        import mujoco

        filter_parent = not (m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_FILTERPARENT))
        weld = m.body_weldid
        pairs = []
        for g in sorted(set(chosen)):
            for h in range(m.ngeom):
                if h == g or (h in chosen and h < g):  # each pair once
                    continue
                w1, w2 = weld[m.geom_bodyid[g]], weld[m.geom_bodyid[h]]
                if w1 == w2:
                    continue
                if filter_parent and w1 and w2 and (weld[m.body_parentid[w1]] == w2 or weld[m.body_parentid[w2]] == w1):
                    continue
                if not (m.geom_contype[g] & m.geom_conaffinity[h] or m.geom_contype[h] & m.geom_conaffinity[g]):
                    continue
                pairs.append((g, h))
        return np.array(pairs, dtype=np.intp).reshape(-1, 2)

    def contacts(self, q: np.ndarray) -> list[tuple[int, int, float, np.ndarray, np.ndarray]]:
        """(geom1, geom2, signed distance, nearest point on geom1, on geom2) of every candidate
        pair closer than the margin (distance < 0: penetration)."""
        m, d = self.model, self.data
        d.qpos[self.qpos_index] = q
        self._mj.mj_kinematics(m, d)
        self._mj.mj_comPos(m, d)  # for mj_jac in __call__
        g1, g2 = self.pairs[:, 0], self.pairs[:, 1]
        c = d.geom_xpos[g1] - d.geom_xpos[g2]
        centres = np.sqrt(c[:, 0] * c[:, 0] + c[:, 1] * c[:, 1] + c[:, 2] * c[:, 2])
        reach = m.geom_rbound[g1] + m.geom_rbound[g2] + self.margin
        near = np.flatnonzero((centres < reach) | (m.geom_rbound[g1] == 0) | (m.geom_rbound[g2] == 0))  # 0: a plane
        found = []
        for p in near:
            a, b = int(g1[p]), int(g2[p])
            dist = self._mj.mj_geomDistance(m, d, a, b, self.margin, self._fromto)
            if dist < self.margin:
                found.append((a, b, float(dist), self._fromto[:3].copy(), self._fromto[3:].copy()))
        return found

    def __call__(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, d = self.model, self.data
        rows, jacs = [], []
        for g1, g2, dist, p1, p2 in self.contacts(q):
            # p2 − p1 = dist · n, n the unit normal from geom1 to geom2 (either sign of dist)
            gap = p2 - p1
            length = float(np.sqrt(gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2]))
            if length == 0.0:  # touching exactly: no direction, no gradient from this pair
                continue
            normal = gap / (length if dist >= 0 else -length)
            self._mj.mj_jac(m, d, self._jp1, None, p1, m.geom_bodyid[g1])
            self._mj.mj_jac(m, d, self._jp2, None, p2, m.geom_bodyid[g2])
            # dist grows as p2 − p1 grows along n. Written out, not `normal @ ...`: a BLAS
            # product's rounding depends on the CPU (see the module docstring).
            rel = self._jp2 - self._jp1
            jd = normal[0] * rel[0] + normal[1] * rel[1] + normal[2] * rel[2]
            rows.append(self.weight * (self.margin - dist))
            jacs.append(self.weight * jd[self.qvel_index])
        if not rows:
            return np.zeros(0), np.zeros((0, len(self.qpos_index)))
        return np.array(rows), np.vstack(jacs)
