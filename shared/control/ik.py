"""Damped least-squares inverse kinematics over a subset of DOFs, against site Jacobians.

Minimizes Σᵢ wᵢ‖pᵢ(q) − targetᵢ‖² + λ‖q − q_ref‖² over the chosen DOFs (Levenberg–Marquardt
steps, each solved with ``numpy.linalg.solve`` on the small normal equations; never an explicit
inverse), clipping to the joint limits after every step. The regularization toward ``q_ref``
is what picks a natural posture among Ares's redundant solutions (the paper's point in §IV).

Usage::

    result = solve_ik(robot, q_start, dofs_index, [Task("l_fist", target)], q_ref=q_start)
    result.q, result.error_m
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Kinematics(Protocol):
    """What IK needs from the robot model (shared.robot.Robot provides it)."""

    def site_position(self, site: str, q: np.ndarray) -> np.ndarray: ...

    def site_jacobian(self, site: str, q: np.ndarray) -> np.ndarray: ...


ExtraResiduals = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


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
    iterations: int


def solve_ik(kin: Kinematics, q0: np.ndarray, index: Sequence[int] | np.ndarray, tasks: Sequence[Task], *,
             q_ref: np.ndarray | None = None, regularization: float = 1e-3,
             ref_weights: np.ndarray | None = None, limits: np.ndarray | None = None,
             iterations: int = 60, tol_m: float = 1e-5, damping: float = 1e-4,
             max_step_rad: float = 0.3, extra: ExtraResiduals | None = None) -> IKResult:
    """Solve IK for ``tasks`` moving only the DOFs ``index``; see the module docstring.

    ``extra(q) -> (r, J)`` adds weighted residual rows (m,) with Jacobians (m, n_dofs), e.g. the
    clearance between the arms and the body (see :class:`ClearanceResiduals`).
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
    lo = hi = None
    if limits is not None:
        limits = np.asarray(limits, dtype=np.float64)
        lo, hi = limits[index, 0], limits[index, 1]

    def residuals(qv: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[float]]:
        rows, jacs, errs = [], [], []
        for task in tasks:
            axes = np.asarray(task.axes, dtype=bool)
            r = np.asarray(task.target, dtype=np.float64) - kin.site_position(task.site, qv)
            errs.append(float(np.linalg.norm(r[axes])))
            sw = np.sqrt(task.weight)
            rows.append(sw * r[axes])
            jacs.append(sw * np.asarray(kin.site_jacobian(task.site, qv))[axes][:, index])
        if extra is not None:
            r_x, j_x = extra(qv)
            if r_x.size:
                rows.append(r_x)
                jacs.append(j_x[:, index])
        return np.concatenate(rows), np.vstack(jacs), errs

    it = 0
    r, J, errs = residuals(q)
    for it in range(1, iterations + 1):
        dq_ref = (ref - q)[index]
        A = J.T @ J + np.diag(regularization * w_ref + damping)
        b = J.T @ r + regularization * w_ref * dq_ref
        # Active set: a DOF at a limit whose step pushes outward is frozen and the step re-solved,
        # so clipping does not silently cancel part of a coupled step (which stalls plain LM).
        free = np.ones(n, dtype=bool)
        step = np.zeros(n)
        for _ in range(n + 1):
            step[:] = 0.0
            if free.any():
                step[free] = np.linalg.solve(A[np.ix_(free, free)], b[free])
            if lo is None:
                break
            qi = q[index]
            blocked = free & (((qi <= lo + 1e-9) & (step < 0)) | ((qi >= hi - 1e-9) & (step > 0)))
            if not blocked.any():
                break
            free &= ~blocked
        biggest = float(np.max(np.abs(step))) if n else 0.0
        if biggest > max_step_rad:
            step *= max_step_rad / biggest
        q_new = q.copy()
        q_new[index] += step
        if lo is not None:
            q_new[index] = np.clip(q_new[index], lo, hi)
        q = q_new
        r, J, errs = residuals(q)
        if biggest < 1e-7 or (errs[0] < tol_m and biggest < 1e-4):
            break
    return IKResult(q=q, error_m=errs[0], errors_m=errs, iterations=it)


class ClearanceResiduals:
    """Soft clearance between chosen geoms (e.g. the arms) and everything they may collide with.

    Uses MuJoCo's own collision detection with a margin on the chosen geoms: every contact closer
    than ``margin_m`` gives one residual ``weight·(margin − dist)`` whose Jacobian is the contact
    normal times the relative Jacobian of the two contact points, so IK pushes limbs out of (and
    keeps them a little away from) the body. Works on its own MjData; needs ``robot.model``,
    ``robot.qpos_index`` and ``robot.qvel_index`` (shared.robot.Robot has them).
    """

    def __init__(self, robot, geoms: Sequence[int], margin_m: float = 0.02, weight: float = 10.0) -> None:
        import mujoco

        self._mj = mujoco
        self.model = robot.model
        self.data = mujoco.MjData(self.model)
        self.qpos_index, self.qvel_index = robot.qpos_index, robot.qvel_index
        self.geoms = np.asarray(geoms, dtype=np.intp)
        self.margin = float(margin_m)
        self.weight = float(weight)
        self._saved = self.model.geom_margin.copy()
        self._jp1 = np.zeros((3, self.model.nv))
        self._jp2 = np.zeros((3, self.model.nv))

    def contacts(self, q: np.ndarray) -> list[tuple[int, int, float, np.ndarray, np.ndarray]]:
        """(geom1, geom2, distance, position, normal) of every pair closer than the margin."""
        m, d = self.model, self.data
        d.qpos[self.qpos_index] = q
        m.geom_margin[self.geoms] = self.margin
        try:
            self._mj.mj_fwdPosition(m, d)
        finally:
            m.geom_margin[:] = self._saved
        return [(int(c.geom1), int(c.geom2), float(c.dist), c.pos.copy(), c.frame[:3].copy())
                for c in d.contact[: d.ncon] if c.dist < self.margin]

    def __call__(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, d = self.model, self.data
        rows, jacs = [], []
        for g1, g2, dist, pos, normal in self.contacts(q):
            p1, p2 = pos - 0.5 * dist * normal, pos + 0.5 * dist * normal
            self._mj.mj_jac(m, d, self._jp1, None, p1, m.geom_bodyid[g1])
            self._mj.mj_jac(m, d, self._jp2, None, p2, m.geom_bodyid[g2])
            # the normal points from geom1 to geom2: dist grows as p2 - p1 grows along it
            jd = normal @ (self._jp2 - self._jp1)
            rows.append(self.weight * (self.margin - dist))
            jacs.append(self.weight * jd[self.qvel_index])
        if not rows:
            return np.zeros(0), np.zeros((0, len(self.qpos_index)))
        return np.array(rows), np.vstack(jacs)
