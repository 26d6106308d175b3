"""One module per primitive file (§IV-A): precondition, trajectory by interpolation from mixing
parameters or from a target, and activation as an open-loop :class:`~.playback.Movement`.

From a target xyz (the adverb space *is* the effector's target position), the plan is IK over
the exemplar space: adverbs = target (clipped into the exemplars' box), then a few fixed-point
steps in adverb space (adverbs += target − FK(end posture)), then a few damped least-squares
Jacobian iterations on the primitive's DOFs against the robot model so the effector ends within
``refine_tol_m``. The joint-space correction is blended in with the minimum-jerk profile.

Usage::

    module = PrimitiveModule(Primitive.load("models/primitives/jab.json"), guard_q, ares.DOF_NAMES,
                             robot=Robot.load())
    plan = module.plan(PerformRequest(primitive="jab", target=[0.5, 0.2, 1.5]))   # or raises Rejection
    movement = module.activate(plan, start_time=sim_t)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from shared import limits
from shared.control.ik import Kinematics, Task, solve_ik
from shared.control.playback import Movement
from shared.interpolation import InterpolationError
from shared.messages import PerformRequest, RejectCode
from shared.primitive import Primitive


class Rejection(Exception):
    """A perform request the controller will not run; ``code`` is a shared.messages.RejectCode."""

    def __init__(self, code: RejectCode, reason: str) -> None:
        reason = limits.clip(reason)  # it goes into the reply, the event, the report and the log
        super().__init__(f"{code}: {reason}")
        self.code: RejectCode = code
        self.reason = reason


@dataclass(frozen=True)
class PlanSettings:
    min_duration_s: float = 0.1
    max_duration_s: float = 5.0
    adverb_iterations: int = 3
    # Linearizations (Jacobians) of the refinement IK; a rejected trial step costs one FK only.
    # 8, not the 5 of the old IK that took every step: the improving-steps-only IK needs a few
    # more near a straight arm, then matches it (82 targets: worst 1.15 cm either way) at a
    # third of its time per solve, because it stops at refine_tol_m (see docs).
    refine_iterations: int = 8
    refine_tol_m: float = 0.005
    max_residual_m: float = 0.05  # worse than this after refinement: the target is unreachable
    lookahead_s: float = 0.0


@dataclass
class Plan:
    primitive: str
    params: np.ndarray  # adverb point used for interpolation
    duration_s: float
    coefficients: np.ndarray  # (dofs, k)
    correction: np.ndarray | None = None
    target: np.ndarray | None = None
    predicted_error_m: float | None = None
    notes: list[str] = field(default_factory=list)


class PrimitiveModule:
    """Wraps one :class:`~shared.primitive.Primitive` for the controller."""

    priority = 10  # above the defensive posture (0) in the motor controller's arbitration

    def __init__(self, primitive: Primitive, guard: np.ndarray, dof_names: Sequence[str], *,
                 robot: Kinematics | None = None, settings: PlanSettings = PlanSettings()) -> None:
        self.primitive = primitive
        self.name = primitive.name
        self.settings = settings
        self.robot = robot
        names = {n: i for i, n in enumerate(dof_names)}
        missing = [d for d in primitive.dofs if d not in names]
        if missing:
            raise ValueError(f"primitive {primitive.name}: DOFs {missing[:5]} are not in the robot")
        self.index = np.array([names[d] for d in primitive.dofs], dtype=np.intp)
        self.guard = np.asarray(guard, dtype=np.float64).copy()
        if self.guard.shape != (len(dof_names),):
            raise ValueError(f"guard must have shape ({len(dof_names)},), got {self.guard.shape}")
        self.ranges = primitive.adverb_ranges  # what requests may ask for (file's adverb min/max)
        interp = primitive.interpolator
        self.box_lo, self.box_hi = interp.lower.copy(), interp.upper.copy()  # the exemplars' span

    # ------------------------------------------------------------------ precondition (§IV-B)
    def precondition(self, posture: str, achieved: bool) -> bool:
        """True when the defensive posture this primitive starts from has been achieved."""
        return achieved and posture == self.primitive.precondition.posture

    # ------------------------------------------------------------------ planning
    def range_text(self) -> str:
        return ", ".join(f"{a.name} in [{a.min:.3f}, {a.max:.3f}] {a.unit}".rstrip()
                         for a in self.primitive.adverbs)

    def _check_range(self, point: np.ndarray, what: str) -> None:
        bad = [(a, v) for a, v in zip(self.primitive.adverbs, point) if not (a.min - 1e-9 <= v <= a.max + 1e-9)]
        if bad:
            names = ", ".join(f"{a.name}={v:.3f}" for a, v in bad)
            raise Rejection("out_of_range", f"{what} {names} is outside the range of {self.name}: {self.range_text()}")

    def _duration(self, requested: float | None, interpolated: float) -> float:
        s = self.settings
        if requested is None:
            return float(np.clip(interpolated, s.min_duration_s, s.max_duration_s))
        if not (s.min_duration_s <= requested <= s.max_duration_s):
            raise Rejection("bad_duration",
                            f"duration_s={requested:g} is outside [{s.min_duration_s:g}, {s.max_duration_s:g}] s")
        return float(requested)

    def end_posture(self, coefficients: np.ndarray) -> np.ndarray:
        """Full joint vector at the end of a variation (guard elsewhere)."""
        from shared import rbf

        q = self.guard.copy()
        q[self.index] = rbf.evaluate(coefficients, np.array([1.0]))[0]
        return q

    def plan(self, request: PerformRequest) -> Plan:
        """Validate and plan a request for this primitive; raises :class:`Rejection`."""
        n_adv = len(self.primitive.adverbs)
        if request.params is not None:
            if len(request.params) != n_adv:
                raise Rejection("malformed", f"{self.name} takes {n_adv} params "
                                f"({', '.join(self.primitive.adverb_names)}), got {len(request.params)}")
            point = np.array(request.params, dtype=np.float64)
            self._check_range(point, "params")
            coeffs, interp_duration = self._variation(point)
            return Plan(self.name, point, self._duration(request.duration_s, interp_duration), coeffs)
        if request.target is not None:
            return self._plan_target(np.array(request.target, dtype=np.float64), request.duration_s)
        point = self.ranges.mean(axis=1)  # default: the middle of the range
        coeffs, interp_duration = self._variation(point)
        return Plan(self.name, point, self._duration(request.duration_s, interp_duration), coeffs)

    def _variation(self, point: np.ndarray) -> tuple[np.ndarray, float]:
        try:
            return self.primitive.variation(point)
        except InterpolationError as exc:  # only reachable for params beyond the exemplars' span
            raise Rejection("out_of_range", f"{exc}; {self.name} accepts {self.range_text()}") from None

    def _plan_target(self, target: np.ndarray, duration: float | None) -> Plan:
        effector = self.primitive.effector
        if effector is None or not all(a.name.startswith("target_") for a in self.primitive.adverbs) or target.size != 3:
            raise Rejection("malformed", f"{self.name} has no target adverbs (xyz of an effector); give params")
        self._check_range(target, "target")
        s = self.settings
        point = np.clip(target, self.box_lo, self.box_hi)
        coeffs, interp_duration = self._variation(point)
        duration_s = self._duration(duration, interp_duration)
        if self.robot is None:  # no model: pure interpolation
            return Plan(self.name, point, duration_s, coeffs, target=target)
        q_end = self.end_posture(coeffs)
        err = target - self.robot.site_position(effector, q_end)
        best = (float(np.linalg.norm(err)), point, coeffs, q_end)
        for _ in range(s.adverb_iterations):  # fixed-point steps in adverb space (dFK/dadverb ≈ I)
            if best[0] < s.refine_tol_m:
                break
            point = np.clip(best[1] + err, self.box_lo, self.box_hi)
            coeffs, interp_duration = self._variation(point)
            q_end = self.end_posture(coeffs)
            err = target - self.robot.site_position(effector, q_end)
            if float(np.linalg.norm(err)) < best[0]:
                best = (float(np.linalg.norm(err)), point, coeffs, q_end)
            else:
                break
        error, point, coeffs, q_end = best
        if duration is None:
            duration_s = self._duration(None, self._variation(point)[1])
        correction = None
        if error > s.refine_tol_m and s.refine_iterations > 0:
            limits = getattr(self.robot, "limits", None)
            result = solve_ik(self.robot, q_end, self.index, [Task(effector, target)], q_ref=q_end,
                              regularization=1e-4, limits=limits, iterations=s.refine_iterations,
                              tol_m=s.refine_tol_m)
            if result.error_m < error:
                correction = result.q[self.index] - q_end[self.index]
                error = result.error_m
        if error > s.max_residual_m:
            raise Rejection("out_of_range", f"target {np.round(target, 3).tolist()} is not reachable by {self.name}: "
                            f"best effector error {100 * error:.1f} cm; {self.name} accepts {self.range_text()}")
        return Plan(self.name, point, duration_s, coeffs, correction=correction, target=target,
                    predicted_error_m=error)

    def activate(self, plan: Plan, start_time: float, movement_id: str) -> Movement:
        return Movement(id=movement_id, primitive=self.name, index=self.index, coefficients=plan.coefficients,
                        duration_s=plan.duration_s, start_time=start_time, correction=plan.correction,
                        params=plan.params.tolist(),
                        target=None if plan.target is None else plan.target.tolist(),
                        lookahead_s=self.settings.lookahead_s)
