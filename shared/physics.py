"""The simulator's physics and command checking, free of any bus code (unit-testable).

:class:`Physics` owns one MuJoCo ``MjData``; only the physics thread may call :meth:`step_until`
and :meth:`state`. Commands arrive on other threads: :meth:`validate` is pure (reads only
immutable model data), and :meth:`set_targets` stashes targets under a lock; the next
:meth:`step_until` copies them into ``data.ctrl`` (and gains into the actuators) before stepping.
A rejected command changes nothing, so the robot keeps its last good targets.

Usage::

    physics = Physics.load()
    update = physics.validate(decode_joint_command(payload))   # raises CommandError
    physics.set_targets(update)
    physics.step_until(0.5)
    positions, velocities = physics.state()
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from shared.codec import JointCommand
from shared.robot import Robot, load_model

LIMIT_TOLERANCE_RAD = 1e-9  # a target exactly at a limit is fine; anything beyond is rejected
MAX_GAIN_FACTOR = 10.0  # kp overrides above 10x the model's gain would make the servo unstable


class CommandError(ValueError):
    """A command that is rejected as a whole; ``code`` is the ErrorReport code."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(detail)
        self.code = code
        self.detail = detail


@dataclass(frozen=True)
class TargetUpdate:
    """A validated command: DOF indices, targets (rad) and optional stiffnesses."""

    index: np.ndarray
    positions: np.ndarray
    kp: np.ndarray | None = None


class Physics:
    """Ares stepped by MuJoCo with a position servo per DOF; see the module docstring."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        robot = Robot(model)  # names, indices and limits only
        self.dof_names = robot.dof_names
        self._index = {n: i for i, n in enumerate(self.dof_names)}
        self.limits = robot.limits
        self.qpos_index, self.qvel_index = robot.qpos_index, robot.qvel_index
        self.actuator_index = np.array([model.actuator(n).id for n in self.dof_names], dtype=np.intp)
        self.default_kp = model.actuator_gainprm[self.actuator_index, 0].copy()
        self.timestep = float(model.opt.timestep)
        self._lock = threading.Lock()
        self._targets = np.zeros(len(self.dof_names))
        self._kp = self.default_kp.copy()
        self._dirty = True
        mujoco.mj_forward(model, self.data)

    @classmethod
    def load(cls, path: str | Path | None = None, free_floating: bool = False) -> Physics:
        return cls(load_model(path, free_floating))

    # --------------------------------------------------------------- commands (any thread)
    def validate(self, cmd: JointCommand) -> TargetUpdate:
        """Check a decoded command against the robot; raises :class:`CommandError`."""
        names = cmd.names
        if len(names) == 0:
            raise CommandError("empty", "command names no joints")
        unknown = [n for n in names if n not in self._index]
        if unknown:
            raise CommandError("unknown_joint", f"unknown joints {unknown[:5]} (names look like 'r_shoulder_y')")
        if len(set(names)) != len(names):
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise CommandError("duplicate_joint", f"joints named twice: {dupes[:5]}")
        index = np.array([self._index[n] for n in names], dtype=np.intp)
        positions = np.asarray(cmd.positions, dtype=float)
        if positions.shape != index.shape:
            raise CommandError("wrong_length", f"{len(names)} joint names but {positions.size} positions")
        if not np.isfinite(positions).all():
            raise CommandError("nan", "non-finite target positions")
        lo, hi = self.limits[index, 0], self.limits[index, 1]
        outside = np.flatnonzero((positions < lo - LIMIT_TOLERANCE_RAD) | (positions > hi + LIMIT_TOLERANCE_RAD))
        if outside.size:
            i = outside[0]
            raise CommandError("out_of_limits", f"{outside.size} targets outside the joint limits, e.g. {names[i]} = "
                                                f"{positions[i]:.4f} rad not in [{lo[i]:.4f}, {hi[i]:.4f}]")
        kp = None
        if cmd.kp is not None:
            kp = np.asarray(cmd.kp, dtype=float)
            if kp.shape != index.shape:
                raise CommandError("wrong_length", f"{len(names)} joint names but {kp.size} gains")
            top = self.default_kp[index] * MAX_GAIN_FACTOR
            bad = np.flatnonzero(~np.isfinite(kp) | (kp <= 0) | (kp > top))
            if bad.size:
                i = bad[0]
                raise CommandError("bad_gain", f"gain kp for {names[i]} = {kp[i]:.4g} not in (0, {top[i]:.4g}]")
        return TargetUpdate(index, positions.copy(), None if kp is None else kp.copy())

    def set_targets(self, update: TargetUpdate) -> None:
        """Stash validated targets; they take effect at the next physics step."""
        with self._lock:
            self._targets[update.index] = update.positions
            if update.kp is not None:
                self._kp[update.index] = update.kp
            self._dirty = True

    def targets(self) -> np.ndarray:
        with self._lock:
            return self._targets.copy()

    # --------------------------------------------------------------- physics (one thread)
    @property
    def time(self) -> float:
        return float(self.data.time)

    def step_until(self, t: float) -> int:
        """Step at the model timestep until sim time reaches ``t`` (to half a step); returns steps."""
        self._apply_targets()
        n = int(np.floor((t - self.data.time) / self.timestep + 0.5))
        if n > 0:
            mujoco.mj_step(self.model, self.data, nstep=n)
        return max(n, 0)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, velocities) of the 132 DOF, copies."""
        return self.data.qpos[self.qpos_index].copy(), self.data.qvel[self.qvel_index].copy()

    def is_finite(self) -> bool:
        return bool(np.isfinite(self.data.qpos).all() and np.isfinite(self.data.qvel).all())

    def _apply_targets(self) -> None:
        with self._lock:
            if not self._dirty:
                return
            self.data.ctrl[self.actuator_index] = self._targets
            kp = self._kp.copy()
            self._dirty = False
        # position actuator: force = kp * ctrl - kp * q - kv * qdot
        self.model.actuator_gainprm[self.actuator_index, 0] = kp
        self.model.actuator_biasprm[self.actuator_index, 1] = -kp

