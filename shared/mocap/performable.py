"""A primitive the robot can perform, derived from one fitted on human motion (``ares fit``).

A human-fitted primitive (e.g. ``models/primitives/segments/punch.primitive.json``) holds the
human's arm trajectories retargeted to Ares, starting from the human's own guard, and adverbs that
are where the human's effector ended (Ares forward kinematics of the *whole* retargeted body: the
human turned and leaned the trunk into the punch). The controller can only start a primitive from
its guard (§IV-B), and the same arm angles on Ares's upright trunk aim the fist ~30 cm to the side.
So, per exemplar:

1. **end** — inverse kinematics (:func:`shared.control.ik.solve_ik`, Ares's joint limits, a soft
   clearance against the body) puts the effector at the human exemplar's adverbs (its end
   position), over the human primitive's DOFs plus the spine twists (``spine_XX_z``, which
   share the trunk turn: each has a 1/24 share of the range), regularized toward the human's end
   arm angles and an upright trunk;
2. **path** — the human's trajectory, re-anchored: q(t) = q_h(t) + (1 − s)(guard − q_h(0)) +
   s(q_end − q_h(1)) on the arm, the spine twists s·q_end, with s(t) the minimum-jerk profile —
   the human's timing and shape, starting exactly at the robot's guard and ending at the IK end;
3. samples are clipped into the joint limits and encoded with eqs. 1–6 (a small singular-value
   cutoff keeps the coefficients within ~1e4 instead of the exact fit's ~1e7); the adverbs are the robot's effector end
   position (FK, the guard elsewhere), the file's range their box widened by 3 cm; durations are
   the human's; the precondition is the guard.

Deterministic: same inputs, same file (``models/primitives/derive.py --check``).

Usage::

    robot_punch = derive_performable(Primitive.load(".../punch.primitive.json"), Posture.load(guard), Robot.load())
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from shared import ares, rbf
from shared.control.ik import ClearanceResiduals, Task, solve_ik
from shared.control.posture import Posture
from shared.control.profiles import min_jerk
from shared.decisions import stable_round
from shared.primitive import Adverb, Exemplar, Precondition, Primitive

SPINE_TWIST = tuple(f"{j}_z" for j in ares.SPINE)
SAMPLES = 101
RCOND = 1e-7  # a small singular-value cutoff (shared.rbf): fit MSE ≤ 1e-6 rad², coefficients ≤ ~1e4, not ~1e7
ARM_PARTS = ("shoulder", "elbow", "wrist", "fingers")
TARGET_MARGIN_M = 0.03  # the file's target range: the exemplars' box widened by this on every side


@dataclass(frozen=True)
class DeriveReport:
    """What the derivation measured, per exemplar (the script prints it; tests check it)."""

    end_error_m: list[float]  # robot effector end vs the human's end position
    fit_mse_rad2: list[float]  # RBF fit of the re-anchored path
    clipped: list[int]  # samples moved into the joint limits
    limit_excess_rad: list[float]  # fitted trajectory beyond the limits (on a fine grid), ≥ 0
    min_clearance_m: list[float]  # closest approach of the arm to the body along the path


def derive_performable(human: Primitive, guard: Posture, robot, *, name: str | None = None,
                       log: Callable[[str], None] = print) -> tuple[Primitive, DeriveReport]:
    """The robot-performable version of ``human``; see the module docstring."""
    if human.effector is None or [a.name for a in human.adverbs] != ["target_x", "target_y", "target_z"]:
        raise ValueError(f"{human.name}: need an effector and target_x/y/z adverbs (its end positions)")
    q_guard = guard.vector(ares.DOF_NAMES)
    dofs = list(human.dofs) + [d for d in SPINE_TWIST if d not in human.dofs]
    index = robot.dof_indices(dofs)
    arm = robot.dof_indices(human.dofs)
    spine = robot.dof_indices([d for d in dofs if d not in human.dofs])
    limits = robot.limits
    lo, hi = limits[index, 0], limits[index, 1]
    side = human.effector.split("_")[0]
    clearance = _arm_clearance(robot, side)
    tau = np.linspace(0.0, 1.0, SAMPLES)
    s = min_jerk(tau)[:, None]
    fine = np.linspace(0.0, 1.0, 1001)
    exemplars, report = [], DeriveReport([], [], [], [], [])
    for i, ex in enumerate(human.exemplars):
        q_h = human.exemplar_trajectory(i, tau)  # (SAMPLES, j) the human's arm
        start = q_guard.copy()
        start[arm] = q_h[-1]
        weights = np.ones(len(dofs))
        weights[len(human.dofs):] = 0.1  # the trunk may turn more freely than the arm leaves its shape
        result = solve_ik(robot, start, index, [Task(human.effector, np.array(ex.adverbs))], q_ref=start,
                          regularization=1e-3, ref_weights=weights, limits=limits, iterations=300,
                          extra=clearance)
        q_end = result.q
        path = np.tile(q_guard, (SAMPLES, 1))
        path[:, arm] = q_h + (1 - s) * (q_guard[arm] - q_h[0]) + s * (q_end[arm] - q_h[-1])
        path[:, spine] = q_guard[spine] + s * (q_end[spine] - q_guard[spine])
        angles = path[:, index]
        clipped = int(np.count_nonzero((angles < lo) | (angles > hi)))
        angles = np.clip(angles, lo, hi)
        coeffs = rbf.fit_coefficients(tau, angles, human.rbf_count, rcond=RCOND)
        mse = float(np.mean((rbf.evaluate(coeffs, tau) - angles) ** 2))
        dense = rbf.evaluate(coeffs, fine)
        excess = float(max(0.0, np.max(dense - hi), np.max(lo - dense)))
        q_fit_end = q_guard.copy()
        q_fit_end[index] = rbf.evaluate(coeffs, np.array([1.0]))[0]
        end = robot.site_position(human.effector, q_fit_end)
        full = np.tile(q_guard, (len(fine), 1))
        full[:, index] = dense
        gap = min(_closest(clearance, q) for q in full[::20])
        error = float(np.linalg.norm(end - np.array(ex.adverbs)))
        report.end_error_m.append(error)
        report.fit_mse_rad2.append(mse)
        report.clipped.append(clipped)
        report.limit_excess_rad.append(excess)
        report.min_clearance_m.append(gap)
        log(f"{human.name} exemplar {i}: end {np.round(end, 3).tolist()} vs human {np.round(ex.adverbs, 3).tolist()} "
            f"({100 * error:.2f} cm), trunk turn {np.degrees(q_end[spine].sum()):.1f}°, RBF MSE {mse:.1e} rad², "
            f"{clipped} samples clipped, limit excess {excess:.1e} rad, min clearance {100 * gap:.1f} cm")
        exemplars.append(Exemplar(adverbs=[stable_round(v, 6, f"{human.name} exemplar {i} end {a}")
                                           for v, a in zip(end, "xyz")], duration_s=ex.duration_s,
                                  coefficients=np.round(coeffs, 9).tolist(),
                                  source=f"derived from {human.name} exemplar {i} ({ex.source}): guard start, "
                                         f"IK end at the human's end position"))
    points = np.array([e.adverbs for e in exemplars])
    # Requests may aim a little beyond the exemplars' box (the controller clips into it and refines
    # with IK): the five punches of one clip span only 7 × 18 × 18 cm.
    adverbs = [Adverb(name=a.name, min=round(float(points[:, k].min()) - TARGET_MARGIN_M, 6),
                      max=round(float(points[:, k].max()) + TARGET_MARGIN_M, 6), unit=a.unit)
               for k, a in enumerate(human.adverbs)]  # from 6-decimal values: exact
    pre = Precondition(posture=guard.name, joints={d: round(float(q_guard[robot.dof_index(d)]), 9) for d in dofs},
                       tolerance_rad=guard.tolerance_rad)
    description = (f"{human.description} — for the robot: starts at the {guard.name}, ends where the human's "
                   f"{human.effector} ended (arm and trunk turn by IK), Ares's joint limits")
    return Primitive(name=name or human.name, version=human.version, description=description, dofs=dofs,
                     rbf_count=human.rbf_count, effector=human.effector, adverbs=adverbs, exemplars=exemplars,
                     precondition=pre), report


def _arm_clearance(robot, side: str) -> ClearanceResiduals:
    bodies = {robot.model.body(f"{side}_{p}").id for p in ARM_PARTS}
    geoms = [g for g in range(robot.model.ngeom) if robot.model.geom_bodyid[g] in bodies]
    return ClearanceResiduals(robot, geoms, margin_m=0.02, weight=10.0)


def _closest(clearance: ClearanceResiduals, q: np.ndarray) -> float:
    contacts = clearance.contacts(q)
    return min((c[2] for c in contacts), default=clearance.margin)
