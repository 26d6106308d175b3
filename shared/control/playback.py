"""Open-loop playback of a planned movement on the simulator clock (§IV-A).

A :class:`Movement` starts at a sim time t₀ and lasts exactly ``duration_s``: at a stamp t its
command is the primitive's RBF trajectory at phase (t − t₀)/D (clipped to [0, 1]), plus an
endpoint correction from IK refinement blended in with the minimum-jerk profile, so the start
(the guard) is untouched and the end reaches the refined posture. It is finished at the first
stamp t ≥ t₀ + D, i.e. within one control tick of the requested duration.

Usage::

    mv = Movement(id="a1", primitive="jab", index=idx, coefficients=c, duration_s=0.5,
                  start_time=t0)
    q = mv.positions(t)          # (len(idx),)
    mv.is_finished(t)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared import rbf
from shared.control.profiles import min_jerk

TIME_EPS = 1e-9  # stamps are float seconds; absorb rounding of t0 + D


@dataclass
class Movement:
    id: str
    primitive: str
    index: np.ndarray  # DOF indices into the full joint vector, one per coefficient row
    coefficients: np.ndarray  # (dofs, k)
    duration_s: float
    start_time: float
    correction: np.ndarray | None = None  # (dofs,) added at the end, ramped in by min_jerk
    params: list[float] = field(default_factory=list)
    target: list[float] | None = None
    lookahead_s: float = 0.0  # sample slightly ahead to compensate the servo's one-tick delay

    def __post_init__(self) -> None:
        self.coefficients = np.ascontiguousarray(self.coefficients, dtype=np.float64)
        self.index = np.asarray(self.index, dtype=np.intp)
        if self.coefficients.ndim != 2 or self.coefficients.shape[0] != self.index.shape[0]:
            raise ValueError(f"coefficients {self.coefficients.shape} do not match {self.index.shape[0]} DOFs")
        if not (self.duration_s > 0):
            raise ValueError(f"duration must be > 0, got {self.duration_s}")
        if self.correction is not None:
            self.correction = np.asarray(self.correction, dtype=np.float64)
            if self.correction.shape != self.index.shape:
                raise ValueError(f"correction shape {self.correction.shape} does not match {self.index.shape}")

    @property
    def end_time(self) -> float:
        return self.start_time + self.duration_s

    def phase(self, t: float) -> float:
        return min(1.0, max(0.0, (t - self.start_time + self.lookahead_s) / self.duration_s))

    def positions(self, t: float) -> np.ndarray:
        """Commanded angles (rad) of the movement's DOFs at sim time t."""
        phase = self.phase(t)
        q = rbf.evaluate(self.coefficients, np.array([phase]))[0]
        if self.correction is not None:
            q = q + self.correction * float(min_jerk(phase))
        return q

    def is_finished(self, t: float) -> bool:
        return t >= self.end_time - TIME_EPS
