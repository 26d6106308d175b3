"""Arm features that transfer across people: where the fist is and how bent the elbow is.

People punch with their own joint angles: the same straight punch is 15–40° apart in shoulder,
elbow and wrist angles from one actor to the next (and retargeting keeps each actor's style), so a
primitive fitted from motion capture is recognized on a view of the arm that people share:

* ``{side}_fist_x/y/z``: the fist (site ``{side}_fist``) relative to the shoulder joint, in the
  chest frame (body ``spine_24``), metres — the torso's own turn and lean are taken out;
* ``{side}_elbow_flex``: the angle between upper arm and forearm, radians (0 = straight).

They are a function of the arm's 12 hinges (clavicle, shoulder, elbow, wrist) only, computed by
forward kinematics of Ares's arm chain (body offsets from the MuJoCo model; every body frame is
world-aligned at the zero pose and a joint turns R = Rx(qx) Ry(qy) Rz(qz), as ``shared.robot``).

Usage::

    arm = ArmFeatures.load("r")
    f = arm(q_arm)              # (T, 12) rad in arm.dofs order → (T, 4) in arm.names order
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared import ares

ARM_JOINTS = ("clavicle", "shoulder", "elbow", "wrist")
#: How far each feature moves per radian of joint motion, roughly (an arm is ~0.65 m long): the
#: joint noise reaches the features scaled by this.
NOISE_GAIN = (0.65, 0.65, 0.65, 1.0)
#: The range each feature can take ('other motion' is uniform over it).
RANGE = ((-0.75, 0.75), (-0.75, 0.75), (-0.75, 0.75), (0.0, np.pi))


def _rotations(q: np.ndarray) -> np.ndarray:
    """(T, 3) angles → (T, 3, 3) R = Rx Ry Rz."""
    cx, sx = np.cos(q[:, 0]), np.sin(q[:, 0])
    cy, sy = np.cos(q[:, 1]), np.sin(q[:, 1])
    cz, sz = np.cos(q[:, 2]), np.sin(q[:, 2])
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = cy * cz
    r[:, 0, 1] = -cy * sz
    r[:, 0, 2] = sy
    r[:, 1, 0] = cx * sz + sx * sy * cz
    r[:, 1, 1] = cx * cz - sx * sy * sz
    r[:, 1, 2] = -sx * cy
    r[:, 2, 0] = sx * sz - cx * sy * cz
    r[:, 2, 1] = sx * cz + cx * sy * sz
    r[:, 2, 2] = cx * cy
    return r


@dataclass(frozen=True)
class ArmFeatures:
    side: str  # "l" or "r"
    offsets: np.ndarray  # (5, 3): shoulder in clavicle, elbow in shoulder, wrist in elbow, fist in wrist; clavicle in chest

    @classmethod
    def load(cls, side: str) -> ArmFeatures:
        if side not in ("l", "r"):
            raise ValueError(f"side must be 'l' or 'r', got {side!r}")
        from shared.robot import Robot

        model = Robot.load().model
        offsets = np.array([model.body(f"{side}_shoulder").pos, model.body(f"{side}_elbow").pos,
                            model.body(f"{side}_wrist").pos, model.site(f"{side}_fist").pos,
                            model.body(f"{side}_clavicle").pos], dtype=np.float64)
        return cls(side, offsets)

    @property
    def dofs(self) -> tuple[str, ...]:
        return tuple(f"{self.side}_{j}_{a}" for j in ARM_JOINTS for a in ares.AXES)

    @property
    def names(self) -> tuple[str, ...]:
        return (f"{self.side}_fist_x", f"{self.side}_fist_y", f"{self.side}_fist_z", f"{self.side}_elbow_flex")

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != 12:
            raise ValueError(f"arm angles must have shape (T, 12) in the order {self.dofs}, got {q.shape}")
        o = self.offsets
        rc = _rotations(q[:, 0:3])
        rs = rc @ _rotations(q[:, 3:6])
        re = rs @ _rotations(q[:, 6:9])
        rw = re @ _rotations(q[:, 9:12])
        upper = rs @ o[1]
        fore = re @ o[2]
        fist = upper + fore + rw @ o[3]  # relative to the shoulder, chest axes
        cos = (upper * fore).sum(axis=1) / (np.linalg.norm(upper, axis=1) * np.linalg.norm(fore, axis=1))
        return np.column_stack([fist, np.arccos(np.clip(cos, -1.0, 1.0))])
