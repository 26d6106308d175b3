"""Ares in Rerun: the MuJoCo model's geoms (boxes, capsules, ellipsoids) posed from joint angles.

Each joint stream gets its own copy of the robot under ``/world/<source>/<stream>``; the geoms of
a pose are logged as three batched archetypes (one per geom type), so a frame costs three log
calls however many bodies the model has.

Usage::

    view = RobotGeoms.load("models/robots/ares.xml")
    view.log(rec, "world/robot/ares", names, positions)
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr

from shared.robot import Robot


class RobotGeoms:
    """Poses the Ares model from named joint angles and logs its geoms to a Rerun recording."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        m = robot.model
        kinds = m.geom_type
        self._boxes = np.flatnonzero(kinds == mujoco.mjtGeom.mjGEOM_BOX)
        self._capsules = np.flatnonzero(kinds == mujoco.mjtGeom.mjGEOM_CAPSULE)
        self._ellipsoids = np.flatnonzero((kinds == mujoco.mjtGeom.mjGEOM_ELLIPSOID) | (kinds == mujoco.mjtGeom.mjGEOM_SPHERE))
        self._colors = (np.clip(m.geom_rgba, 0, 1) * 255).astype(np.uint8)
        size = m.geom_size
        self._box_half = size[self._boxes, :3].copy()
        self._cap_radius = size[self._capsules, 0].copy()
        self._cap_half = size[self._capsules, 1].copy()
        sph = kinds[self._ellipsoids] == mujoco.mjtGeom.mjGEOM_SPHERE
        ell = size[self._ellipsoids, :3].copy()
        ell[sph] = size[self._ellipsoids[sph], :1]  # a sphere's three half-axes are its radius
        self._ell_half = ell
        self._geom_body = m.geom_bodyid.copy()
        self._geom_quat = m.geom_quat.copy()  # (w, x, y, z) in the body frame
        self._static_done: set[str] = set()
        self._dof = {name: i for i, name in enumerate(robot.dof_names)}
        self._index_cache: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def load(cls, path: str | Path | None = None) -> RobotGeoms:
        return cls(Robot.load(path))

    def joint_vector(self, names: Sequence[str], positions: np.ndarray) -> np.ndarray:
        """Ares joint vector from a named subset (unknown names ignored, missing DOFs at zero)."""
        key = tuple(names)
        cached = self._index_cache.get(key)
        if cached is None:
            known = [(i, self._dof[n]) for i, n in enumerate(key) if n in self._dof]
            src = np.array([i for i, _ in known], dtype=np.intp)
            dst = np.array([j for _, j in known], dtype=np.intp)
            cached = self._index_cache[key] = (src, dst)
        q = self.robot.zero()
        q[cached[1]] = np.asarray(positions)[cached[0]]
        return q

    def geom_quaternions(self) -> np.ndarray:
        """World (x, y, z, w) quaternion of every geom after the last pose: body quat * geom quat."""
        a = self.robot.data.xquat[self._geom_body]
        b = self._geom_quat
        w = a[:, 0] * b[:, 0] - a[:, 1] * b[:, 1] - a[:, 2] * b[:, 2] - a[:, 3] * b[:, 3]
        x = a[:, 0] * b[:, 1] + a[:, 1] * b[:, 0] + a[:, 2] * b[:, 3] - a[:, 3] * b[:, 2]
        y = a[:, 0] * b[:, 2] - a[:, 1] * b[:, 3] + a[:, 2] * b[:, 0] + a[:, 3] * b[:, 1]
        z = a[:, 0] * b[:, 3] + a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1] + a[:, 3] * b[:, 0]
        return np.stack([x, y, z, w], axis=1)

    def _static(self, rec: rr.RecordingStream, entity: str) -> None:
        """Sizes and colours never change: logged once, so a frame sends only poses."""
        if entity in self._static_done:
            return
        b, c, e = self._boxes, self._capsules, self._ellipsoids
        if len(b):
            rec.log(f"{entity}/boxes", rr.Boxes3D.from_fields(half_sizes=self._box_half, colors=self._colors[b],
                                                              fill_mode="solid"), static=True)
        if len(c):
            rec.log(f"{entity}/capsules", rr.Capsules3D.from_fields(lengths=2 * self._cap_half, radii=self._cap_radius,
                                                                    colors=self._colors[c]), static=True)
        if len(e):
            rec.log(f"{entity}/ellipsoids", rr.Ellipsoids3D.from_fields(half_sizes=self._ell_half, colors=self._colors[e],
                                                                        fill_mode="solid"), static=True)
        self._static_done.add(entity)

    def log(self, rec: rr.RecordingStream, entity: str, names: Sequence[str], positions: np.ndarray) -> None:
        self._static(rec, entity)
        pos, rot = self.robot.geom_poses(self.joint_vector(names, positions))
        quats = self.geom_quaternions()
        if len(self._boxes):
            b = self._boxes
            rec.log(f"{entity}/boxes", rr.Boxes3D.from_fields(centers=pos[b], quaternions=quats[b]))
        if len(self._capsules):
            c = self._capsules
            # MuJoCo capsules are centred on their local z axis; Rerun's start at the origin and run up +z.
            axis = rot[c][:, :, 2]
            rec.log(f"{entity}/capsules", rr.Capsules3D.from_fields(
                translations=pos[c] - axis * self._cap_half[:, None], quaternions=quats[c]))
        if len(self._ellipsoids):
            e = self._ellipsoids
            rec.log(f"{entity}/ellipsoids", rr.Ellipsoids3D.from_fields(centers=pos[e], quaternions=quats[e]))
