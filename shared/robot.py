"""Ares's kinematics for everyone else: names, indices, limits, site positions and Jacobians.

Wraps the MuJoCo model ``models/robots/ares.xml`` (see ``models/robots/generate_ares.py``) with a
*private* ``MjData``; only forward kinematics (``mj_kinematics``, plus ``mj_comPos`` for
Jacobians), never stepping. Repeated calls with the same ``q`` reuse the computed frames.
One instance is NOT thread-safe (every call writes its MjData); give each thread its own.

Conventions (fixed; the retargeter, controller and recorder rely on them):
- DOF names and order are :data:`shared.ares.DOF_NAMES`; joint vectors ``q`` are (132,) radians.
- Zero pose = T-pose standing, facing +x, z up, left = +y, arms along ±y, palms down.
- Every body frame is world-aligned at the zero pose; a joint's hinges turn about the body's
  x, then y, then z axis, each about the frame left by the previous one, so the body's rotation
  relative to its parent is ``R = Rx(qx) @ Ry(qy) @ Rz(qz)`` (MuJoCo right-multiplies each hinge's
  rotation onto the body frame; tests/shared/test_robot.py checks this numerically).
- The pelvis is fixed at (0, 0, 1) m; ``free_floating=True`` adds a free joint (base at its
  default pose here, columns of the base are left out of Jacobians).

Usage::

    robot = Robot.load()
    q = robot.zero()
    q[robot.dof_index("r_elbow_z")] = 1.2
    p = robot.site_position("r_fist", q)        # (3,) world metres
    J = robot.site_jacobian("r_fist", q)        # (3, 132) d p / d q
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import mujoco
import numpy as np

from shared import ares

MODEL_PATH = Path(__file__).resolve().parents[1] / "models" / "robots" / "ares.xml"
SITES = ("l_fist", "r_fist", "l_elbow", "r_elbow", "l_forearm", "r_forearm", "head", "chest")
FREE_JOINT = "pelvis_free"


def load_model(path: str | Path | None = None, free_floating: bool = False) -> mujoco.MjModel:
    """Compile the Ares MJCF; with ``free_floating`` the pelvis gets a free joint (first in qpos)."""
    path = Path(path) if path is not None else MODEL_PATH
    if not free_floating:
        return mujoco.MjModel.from_xml_path(str(path))
    spec = mujoco.MjSpec.from_file(str(path))
    spec.body("pelvis").add_freejoint(name=FREE_JOINT)
    return spec.compile()


def rotation_xyz(qx: float, qy: float, qz: float) -> np.ndarray:
    """R = Rx(qx) @ Ry(qy) @ Rz(qz): a body's rotation relative to its parent for one joint's hinges."""
    cx, sx, cy, sy, cz, sz = np.cos(qx), np.sin(qx), np.cos(qy), np.sin(qy), np.cos(qz), np.sin(qz)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rx @ ry @ rz


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a ⊗ b of quaternions (w, x, y, z), broadcast over leading axes."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors v rotated by unit quaternions q (w, x, y, z), broadcast over leading axes."""
    q = np.asarray(q, dtype=float)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


class Robot:
    """Forward kinematics of Ares on a private MjData (not thread-safe: one instance per thread)."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.dof_names: tuple[str, ...] = ares.DOF_NAMES
        self._index = {name: i for i, name in enumerate(self.dof_names)}
        try:
            self.qpos_index = np.array([model.joint(n).qposadr[0] for n in self.dof_names], dtype=np.intp)
            self.qvel_index = np.array([model.joint(n).dofadr[0] for n in self.dof_names], dtype=np.intp)
        except KeyError as exc:
            raise ValueError(f"model is not Ares: missing joint {exc}") from None
        self.limits = np.array([model.jnt_range[model.joint(n).id] for n in self.dof_names])  # (132, 2) rad
        self._jacp = np.zeros((3, model.nv))
        self._last_q: np.ndarray | None = None
        self._com_done = False
        self._site_ids: dict[str, int] = {}
        self._subset_index: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def load(cls, path: str | Path | None = None, free_floating: bool = False) -> Robot:
        """Ares from ``path`` (default ``models/robots/ares.xml``)."""
        return cls(load_model(path, free_floating))

    # ------------------------------------------------------------------ names and indices
    @property
    def dof_count(self) -> int:
        return len(self.dof_names)

    def dof_index(self, name: str) -> int:
        """Index of a DOF name (e.g. ``r_shoulder_y``) in joint vectors; KeyError names the bad one."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"unknown DOF {name!r} (names look like 'r_shoulder_y')") from None

    def dof_indices(self, names: Iterable[str]) -> np.ndarray:
        return np.array([self.dof_index(n) for n in names], dtype=np.intp)

    def zero(self) -> np.ndarray:
        """The zero pose (T-pose) joint vector."""
        return np.zeros(self.dof_count)

    def joint_vector(self, names: Sequence[str], positions: np.ndarray) -> np.ndarray:
        """The joint vector of a frame that names a subset of DOFs in any order (unknown names are
        ignored, DOFs it leaves out are zero); the index map is cached per names tuple."""
        key = tuple(names)
        cached = self._subset_index.get(key)
        if cached is None:
            known = [(i, self._index[n]) for i, n in enumerate(key) if n in self._index]
            cached = self._subset_index[key] = (np.array([i for i, _ in known], dtype=np.intp),
                                                np.array([j for _, j in known], dtype=np.intp))
        q = self.zero()
        q[cached[1]] = np.asarray(positions)[cached[0]]
        return q

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Per-DOF bool: inside [lo - tol, hi + tol]."""
        q = self._check(q)
        return (q >= self.limits[:, 0] - tol) & (q <= self.limits[:, 1] + tol)

    def clip(self, q: np.ndarray) -> np.ndarray:
        return np.clip(self._check(q), self.limits[:, 0], self.limits[:, 1])

    # ------------------------------------------------------------------ kinematics
    def site_position(self, site: str, q: np.ndarray) -> np.ndarray:
        """World position (3,) of a named site for joint vector ``q`` (132,)."""
        self._kinematics(q)
        return self.data.site_xpos[self._site(site)].copy()

    def site_rotation(self, site: str, q: np.ndarray) -> np.ndarray:
        """World rotation matrix (3, 3) of a site (sites are aligned with their body)."""
        self._kinematics(q)
        return self.data.site_xmat[self._site(site)].reshape(3, 3).copy()

    def site_jacobian(self, site: str, q: np.ndarray) -> np.ndarray:
        """Positional Jacobian (3, 132) of a site with respect to the 132 DOF, at ``q``."""
        self._kinematics(q, com=True)
        mujoco.mj_jacSite(self.model, self.data, self._jacp, None, self._site(site))
        return self._jacp[:, self.qvel_index].copy()

    def body_positions(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World position of every body's frame origin (the joint centres) by body name."""
        self._kinematics(q)
        return {self.model.body(i).name: self.data.xpos[i].copy() for i in range(1, self.model.nbody)}

    def body_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions (nbody, 3), rotations (nbody, 3, 3)) in world, body 0 is the world."""
        self._kinematics(q)
        return self.data.xpos.copy(), self.data.xmat.reshape(-1, 3, 3).copy()

    def body_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions (nbody, 3), quaternions (nbody, 4) as w, x, y, z) in world, body 0 is the world."""
        self._kinematics(q)
        return self.data.xpos.copy(), self.data.xquat.copy()

    def geom_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions (ngeom, 3), rotations (ngeom, 3, 3)) of every geom in world (for drawing)."""
        self._kinematics(q)
        return self.data.geom_xpos.copy(), self.data.geom_xmat.reshape(-1, 3, 3).copy()

    # ------------------------------------------------------------------ internals
    def _check(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.dof_count,):
            raise ValueError(f"joint vector must have shape ({self.dof_count},), got {q.shape}")
        return q

    def _site(self, site: str) -> int:
        sid = self._site_ids.get(site)
        if sid is None:
            sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, site)
            if sid < 0:
                raise KeyError(f"unknown site {site!r} (known: {', '.join(SITES)})")
            self._site_ids[site] = sid
        return sid

    def _kinematics(self, q: np.ndarray, com: bool = False) -> None:
        """Frames for ``q``; ``com`` also computes what Jacobians need (subtree COMs, cdof)."""
        q = self._check(q)
        if self._last_q is None or not np.array_equal(q, self._last_q):
            self.data.qpos[:] = self.model.qpos0
            self.data.qpos[self.qpos_index] = q
            mujoco.mj_kinematics(self.model, self.data)
            self._last_q = q.copy()
            self._com_done = False
        if com and not self._com_done:
            mujoco.mj_comPos(self.model, self.data)
            self._com_done = True


def unknown_dofs(names: Sequence[str]) -> list[str]:
    """The names in ``names`` that are not Ares DOFs (empty if all are known)."""
    known = set(ares.DOF_NAMES)
    return [n for n in names if n not in known]
