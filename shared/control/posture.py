"""The guard posture (one data file) and the *defensive posture* module (§IV-A, IV-B).

The guard is the start posture of every primitive's exemplars, so it is also their precondition.
It is stored once in ``models/primitives/guard.json`` (written by the authoring script) and read
both by the primitives' precondition and by :class:`DefensivePosture`.

The module drives toward the guard whenever no primitive is active: from wherever the commanded
posture was, along a minimum-jerk path whose duration grows with the distance (never faster than
``max_speed_rad_s`` on any DOF, never shorter than ``min_return_s``). The posture counts as
*achieved* when the transition has ended and every guard DOF of the *measured* state is within
``tolerance_rad`` of the guard.

Usage::

    guard = Posture.load("models/primitives/guard.json")
    module = DefensivePosture(guard.vector(ares.DOF_NAMES), guard.tolerance_rad, guard.mask(ares.DOF_NAMES))
    module.engage(now, current_command)        # when a primitive ends (or at start-up)
    cmd = module.command(now)                   # full joint vector
    changed = module.observe(now, measured_q)   # True when achieved flips
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shared.control.profiles import min_jerk
from shared.jsonmodel import load_json_model

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
DEFAULT_GUARD_PATH = Path(__file__).resolve().parents[2] / "models" / "primitives" / "guard.json"


class PostureFileError(ValueError):
    """A posture file that cannot be read or does not validate."""


class Posture(BaseModel):
    """A named whole-body posture: DOF name → angle (rad); DOFs not listed are 0 (the rest pose)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    format: str = Field(default="ares-posture", pattern="^ares-posture$")
    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    robot: str = "ares"
    description: str = ""
    tolerance_rad: FiniteFloat = Field(gt=0, description="max |error| per listed DOF to count as achieved")
    joints: dict[str, FiniteFloat] = Field(min_length=1)
    source: str = ""

    @classmethod
    def load(cls, path: str | Path = DEFAULT_GUARD_PATH) -> Posture:
        return load_json_model(cls, path, PostureFileError)

    def to_json(self) -> str:
        return self.model_dump_json(indent=1) + "\n"

    def differences(self, other: Posture, tol_rad: float = 1e-6) -> list[str]:
        """What makes ``other`` a different posture (empty: the same): angles within ``tol_rad``,
        everything else (names, DOFs, tolerance, source) exactly."""
        mine, theirs = self.model_dump(), other.model_dump()
        a, b = mine.pop("joints"), theirs.pop("joints")
        found = [f"{k}: {mine[k]!r} != {theirs[k]!r}" for k in mine if mine[k] != theirs[k]]
        if set(a) != set(b):
            found.append(f"joints: DOFs {sorted(set(a) ^ set(b))} are in only one of the two")
        found += [f"joints.{k}: {a[k]!r} != {b[k]!r} (|Δ| = {abs(a[k] - b[k]):.2e} rad > {tol_rad:g})"
                  for k in a if k in b and not abs(a[k] - b[k]) <= tol_rad]
        return found

    def vector(self, dof_names: Sequence[str]) -> np.ndarray:
        """The posture as a full joint vector in ``dof_names`` order (unlisted DOFs 0)."""
        index = {n: i for i, n in enumerate(dof_names)}
        unknown = [n for n in self.joints if n not in index]
        if unknown:
            raise PostureFileError(f"posture {self.name!r} names unknown DOFs {unknown[:5]}")
        q = np.zeros(len(dof_names))
        for name, value in self.joints.items():
            q[index[name]] = value
        return q

    def mask(self, dof_names: Sequence[str]) -> np.ndarray:
        """Boolean mask of the DOFs the posture lists (the ones checked for 'achieved')."""
        listed = set(self.joints)
        return np.array([n in listed for n in dof_names], dtype=bool)


class DefensivePosture:
    """Drives toward the guard when engaged and reports when it is achieved."""

    def __init__(self, guard: np.ndarray, tolerance_rad: float, mask: np.ndarray | None = None, *,
                 max_speed_rad_s: float = 3.0, min_return_s: float = 0.4) -> None:
        self.guard = np.asarray(guard, dtype=np.float64).copy()
        if self.guard.ndim != 1:
            raise ValueError(f"guard must be a joint vector, got shape {self.guard.shape}")
        self.mask = np.ones(self.guard.shape, bool) if mask is None else np.asarray(mask, bool)
        if self.mask.shape != self.guard.shape:
            raise ValueError(f"mask shape {self.mask.shape} does not match guard {self.guard.shape}")
        if tolerance_rad <= 0 or max_speed_rad_s <= 0 or min_return_s < 0:
            raise ValueError("tolerance, speed must be > 0 and min_return_s ≥ 0")
        self.tolerance_rad = float(tolerance_rad)
        self.max_speed = float(max_speed_rad_s)
        self.min_return_s = float(min_return_s)
        self._from = self.guard.copy()
        self._t0 = 0.0
        self._duration = 0.0
        self.engaged = False
        self.achieved = False
        self.achieved_since: float | None = None  # sim time 'achieved' last became true
        self.last_error_rad = float("inf")

    def held_s(self, now: float) -> float:
        """How long (sim s) the posture has been achieved without a break; −inf when it is not."""
        return now - self.achieved_since if self.achieved and self.achieved_since is not None else float("-inf")

    def engage(self, now: float, current: np.ndarray) -> float:
        """Start driving from the posture ``current`` (commanded or measured) to the guard; returns the duration."""
        current = np.asarray(current, dtype=np.float64)
        if current.shape != self.guard.shape:
            raise ValueError(f"posture shape {current.shape} does not match guard {self.guard.shape}")
        self._from = current.copy()
        self._t0 = float(now)
        distance = float(np.max(np.abs(self.guard - current))) if current.size else 0.0
        # Minimum jerk peaks at 1.875× the mean speed; keep the peak under max_speed.
        self._duration = max(self.min_return_s, 1.875 * distance / self.max_speed)
        self.engaged = True
        self.achieved = False
        self.achieved_since = None
        return self._duration

    def disengage(self) -> None:
        """A primitive took over: the posture is no longer being held."""
        self.engaged = False
        self.achieved = False
        self.achieved_since = None

    def transition_done(self, now: float) -> bool:
        return now >= self._t0 + self._duration - 1e-9

    def command(self, now: float) -> np.ndarray:
        """The commanded full joint vector at sim time ``now``."""
        if self._duration <= 0.0:
            return self.guard.copy()
        s = min_jerk((now - self._t0) / self._duration)
        return self._from + (self.guard - self._from) * s

    def error(self, measured: np.ndarray) -> float:
        """Max |measured − guard| over the guard's DOFs (rad)."""
        return float(np.max(np.abs(np.asarray(measured)[self.mask] - self.guard[self.mask])))

    def observe(self, now: float, measured: np.ndarray) -> bool:
        """Update 'achieved' from a measured state; True when it changed."""
        self.last_error_rad = self.error(measured)
        achieved = self.engaged and self.transition_done(now) and self.last_error_rad <= self.tolerance_rad
        changed = achieved != self.achieved
        if changed:
            self.achieved_since = float(now) if achieved else None
        self.achieved = achieved
        return changed
