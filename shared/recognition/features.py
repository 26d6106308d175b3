"""Arm features that transfer across people: where the fist is and how bent the elbow is.

People punch with their own joint angles: the same straight punch is 15–40° apart in shoulder,
elbow and wrist angles from one actor to the next (and retargeting keeps each actor's style), so a
primitive fitted from motion capture is recognized on a view of the arm that people share:

* ``{side}_fist_x/y/z``: the fist (site ``{side}_fist``) relative to the shoulder joint, in the
  chest frame (body ``spine_24``), metres — the torso's own turn and lean are taken out;
* ``{side}_elbow_flex``: the angle between upper arm and forearm, radians (0 = straight).

That is the ``position`` kind. Rigs (and the retargeting of each) disagree on the torso's heading
— Bandai-Namco's straight punches end pointing sideways in Ares's chest frame, CMU's forward — so
the fist's horizontal direction is not something people share; the ``reach`` kind keeps only what
a turn of the torso about its vertical axis leaves unchanged:

* ``{side}_reach``: the fist's distance from the shoulder joint, metres (0.64 m arm straight);
* ``{side}_fist_z``: its height above the shoulder in the chest frame, metres;
* ``{side}_elbow_flex``, as above.

They are a function of the arm's 12 hinges (clavicle, shoulder, elbow, wrist) only, computed by
forward kinematics of Ares's arm chain (body offsets from the MuJoCo model; every body frame is
world-aligned at the zero pose and a joint turns R = Rx(qx) Ry(qy) Rz(qz), as ``shared.robot``).

Usage::

    arm = ArmFeatures.load("r")                 # or ArmFeatures.load("r", kind="reach")
    f = arm(q_arm)              # (T, 12) rad in arm.dofs order → (T, len(arm.names)) in arm.names order
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared import ares

ARM_JOINTS = ("clavicle", "shoulder", "elbow", "wrist")


@dataclass(frozen=True)
class FeatureKind:
    """One way of seeing the arm: the features' names (after the side), and per feature how far it
    moves per radian of joint motion (an arm is ~0.65 m long: the joint noise reaches it scaled by
    this), the range it can take ('other motion' is uniform over it) and its noise floor."""

    names: tuple[str, ...]
    noise_gain: tuple[float, ...]
    range: tuple[tuple[float, float], ...]
    floor: tuple[float, ...]  # a centimetre, a degree


_M, _FLEX = (-0.75, 0.75), (0.0, np.pi)
#: The feature kinds (``TrackingOptions.people_features`` picks one); ``position`` is the default.
FEATURE_KINDS: dict[str, FeatureKind] = {
    "position": FeatureKind(("fist_x", "fist_y", "fist_z", "elbow_flex"), (0.65, 0.65, 0.65, 1.0),
                            (_M, _M, _M, _FLEX), (0.01, 0.01, 0.01, float(np.radians(1.0)))),
    "reach": FeatureKind(("reach", "fist_z", "elbow_flex"), (0.65, 0.65, 1.0), ((0.0, 0.75), _M, _FLEX),
                         (0.01, 0.01, float(np.radians(1.0)))),
}
DEFAULT_FEATURES = "position"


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
    kind: str = DEFAULT_FEATURES

    @classmethod
    def load(cls, side: str, kind: str = DEFAULT_FEATURES) -> ArmFeatures:
        if side not in ("l", "r"):
            raise ValueError(f"side must be 'l' or 'r', got {side!r}")
        if kind not in FEATURE_KINDS:
            raise ValueError(f"unknown arm feature kind {kind!r}; known: {', '.join(sorted(FEATURE_KINDS))}")
        from shared.robot import Robot

        model = Robot.load().model
        offsets = np.array([model.body(f"{side}_shoulder").pos, model.body(f"{side}_elbow").pos,
                            model.body(f"{side}_wrist").pos, model.site(f"{side}_fist").pos,
                            model.body(f"{side}_clavicle").pos], dtype=np.float64)
        return cls(side, offsets, kind)

    @property
    def dofs(self) -> tuple[str, ...]:
        return tuple(f"{self.side}_{j}_{a}" for j in ARM_JOINTS for a in ares.AXES)

    @property
    def spec(self) -> FeatureKind:
        return FEATURE_KINDS[self.kind]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"{self.side}_{n}" for n in self.spec.names)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """The features (T, len(names)) of arm angles (T, 12)."""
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
        flex = np.arccos(np.clip(cos, -1.0, 1.0))
        if self.kind == "reach":
            return np.column_stack([np.linalg.norm(fist, axis=1), fist[:, 2], flex])
        return np.column_stack([fist, flex])
