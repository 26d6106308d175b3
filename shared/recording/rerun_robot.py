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

from shared.robot import Robot, quat_multiply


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
        self._shapes_done: set[str] = set()

    @classmethod
    def load(cls, path: str | Path | None = None) -> RobotGeoms:
        return cls(Robot.load(path))

    def joint_vector(self, names: Sequence[str], positions: np.ndarray) -> np.ndarray:
        """Ares joint vector from a named subset (unknown names ignored, missing DOFs at zero)."""
        return self.robot.joint_vector(names, positions)

    def geom_quaternions(self) -> np.ndarray:
        """World (x, y, z, w) quaternion of every geom after the last pose: body quat * geom quat."""
        wxyz = quat_multiply(self.robot.data.xquat[self._geom_body], self._geom_quat)
        return wxyz[:, [1, 2, 3, 0]]

    def _shapes(self, rec: rr.RecordingStream, entity: str) -> None:
        """Sizes and colours never change: logged once, with the first pose and at its time (not as
        static data, which would show unposed geoms at the origin on timelines this stream has no
        pose on, and before its first pose), so a frame after it sends only poses."""
        if entity in self._shapes_done:
            return
        b, c, e = self._boxes, self._capsules, self._ellipsoids
        if len(b):
            rec.log(f"{entity}/boxes", rr.Boxes3D.from_fields(half_sizes=self._box_half, colors=self._colors[b],
                                                              fill_mode="solid"))
        if len(c):
            rec.log(f"{entity}/capsules", rr.Capsules3D.from_fields(lengths=2 * self._cap_half, radii=self._cap_radius,
                                                                    colors=self._colors[c], fill_mode="solid"))
        if len(e):
            rec.log(f"{entity}/ellipsoids", rr.Ellipsoids3D.from_fields(half_sizes=self._ell_half, colors=self._colors[e],
                                                                        fill_mode="solid"))
        self._shapes_done.add(entity)

    def log(self, rec: rr.RecordingStream, entity: str, names: Sequence[str], positions: np.ndarray) -> None:
        self._shapes(rec, entity)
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
