"""Retargeting a mocap clip to Ares's 132 joint angles, rotation-matrix based, with a quality check.

Per frame and source joint S: the world rotation relative to the rest pose,
``D_S = G_S(t) · G_S(rest)⁻¹``, with the clip's heading (yaw of the hip line) removed because
Ares's pelvis is fixed facing +x. ``D_S`` is re-expressed in Ares's world axes (``C · D · Cᵀ``,
C from the map's up/forward). Ares body frames are world-aligned at the zero pose, so ``C D Cᵀ``
*is* the world rotation the Ares body should have; its rotation relative to the Ares parent body
is decomposed as ``Rx·Ry·Rz`` (the hinge order) and clamped to the joint limits. A chain of Ares
joints driven by one source joint (the 24 spine joints) shares the relative rotation equally.

Rest pose: the map's ``zero`` or ``frame`` pose, then each source bone named in ``limbs`` is
turned by the smallest rotation that makes it point like the matching Ares bone at the zero pose
(joints without such a bone inherit their parent's correction). So the rest pose retargets to
Ares's zero pose, and a skeleton whose zero pose is not a T-pose (Bandai-Namco) still works.
Directions leave a twist about each bone open: the map's calibrated ``twist_deg`` closes it
(``shared.mocap.twist``; searched per clip when a map has none).

Quality: per limb, the angle between the source bone (heading removed, in Ares axes) and the
same bone of Ares by MuJoCo forward kinematics of the clamped angles; median per limb and overall.

Usage::

    result = retarget(read_motion("02_05.amc"))            # map found from the joint names
    result.q            # (frames, 132) radians, shared.ares.DOF_NAMES order
    result.quality.median_deg, result.clamp_rate
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from shared import ares
from shared.mocap.motion import Motion
from shared.mocap.skeletons import END, SkeletonMap, find_map
from shared.mocap.twist import TWIST_FRAMES, tune_twists
from shared.robot import Robot

QUALITY_MAX_FRAMES = 600  # FK on at most this many evenly spaced frames per clip
TARGET_MEDIAN_DEG = 10.0
CLAMP_TOLERANCE_DEG = 1.0  # a frame counts as clamped if some DOF was moved by more than this


@dataclass
class QualityReport:
    """Angles (degrees) between source and Ares bone directions."""

    per_limb: dict[str, float]  # limb -> median over frames
    median_deg: float  # over every (limb, frame)
    p90_deg: float
    frames_checked: int
    angles: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # every (limb, frame) angle

    def as_dict(self) -> dict:
        return {"median_deg": round(self.median_deg, 3), "p90_deg": round(self.p90_deg, 3),
                "frames_checked": self.frames_checked,
                "per_limb_median_deg": {k: round(v, 3) for k, v in self.per_limb.items()}}


@dataclass
class Retargeted:
    """Ares joint angles for every output frame, with where they came from and what was clamped."""

    q: np.ndarray  # (F, 132) rad
    times: np.ndarray  # (F,) s from the clip's first frame
    frames: np.ndarray  # (F,) source frame number (file numbering) nearest each output frame
    fps: float
    source: str
    map_name: str
    clamped: np.ndarray  # (F,) bool: some DOF was clamped by more than CLAMP_TOLERANCE_DEG
    clamp_counts: dict[str, int] = field(default_factory=dict)  # DOF -> clamped frames
    quality: QualityReport | None = None

    @property
    def frame_count(self) -> int:
        return int(self.q.shape[0])

    @property
    def clamp_rate(self) -> float:
        return float(self.clamped.mean()) if self.frame_count else 0.0


def _min_rotation(a: np.ndarray, b: np.ndarray) -> Rotation:
    """Smallest rotation taking direction a onto direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return Rotation.identity()
        perp = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp))
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c))


def _heading(positions: np.ndarray, right: int, left: int, left_dir: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(F,) yaw (rad, about up) of the hip line right->left relative to the map's left direction."""
    v = positions[:, left] - positions[:, right]
    v = v - np.outer(v @ up, up)
    norm = np.linalg.norm(v, axis=1)
    psi = np.arctan2(np.cross(left_dir, v) @ up, v @ left_dir)
    # a hip line pointing straight up (lying on one side) has no heading: keep the previous one
    bad = norm < 0.1 * np.linalg.norm(positions[:, left] - positions[:, right], axis=1)  # within ~6° of vertical
    for i in np.flatnonzero(bad):
        psi[i] = psi[i - 1] if i > 0 else 0.0
    return psi


def euler_xyz_within(local: Rotation, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(F, 3) angles with R = Rx·Ry·Rz; of the two Euler solutions, the one nearer the limits (lo, hi (3,))."""
    with warnings.catch_warnings():  # gimbal lock (|y| = 90°) still gives a valid decomposition
        warnings.simplefilter("ignore", UserWarning)
        a = local.as_euler("XYZ")  # intrinsic x-y-z: R = Rx(a0) @ Ry(a1) @ Rz(a2)
    b = np.stack([a[:, 0] + np.pi, np.pi - a[:, 1], a[:, 2] + np.pi], axis=1)
    b = (b + np.pi) % (2 * np.pi) - np.pi

    def excess(x: np.ndarray) -> np.ndarray:
        return (np.maximum(lo - x, 0) + np.maximum(x - hi, 0)).sum(axis=1)

    use_b = excess(b) < excess(a) - 1e-12
    return np.where(use_b[:, None], b, a)


class Retargeter:
    """Reusable retargeting state for one robot model (limits, tree, zero-pose bone directions)."""

    def __init__(self, robot: Robot | None = None) -> None:
        self.robot = robot or Robot.load()
        model = self.robot.model
        self.parent: dict[str, str | None] = {}
        for j in ares.JOINTS:
            pid = model.body_parentid[model.body(j).id]
            name = model.body(pid).name
            self.parent[j] = name if name in ares.JOINTS else None
        self.limits = self.robot.limits.reshape(len(ares.JOINTS), 3, 2)
        q0 = self.robot.zero()
        self._zero_frames = self.robot.body_frames(q0)

    # -------------------------------------------------------------- Ares geometry
    def _ares_point(self, name: str, xpos: np.ndarray, q: np.ndarray) -> np.ndarray:
        if name.startswith("site:"):
            return self.robot.site_position(name[5:], q)
        return xpos[self.robot.model.body(name).id]

    def ares_bone(self, spec: tuple, q: np.ndarray, frames: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """World direction (unnormalized) of an Ares bone ``(body, body|site:name|(x, y, z))`` at q."""
        xpos, xmat = self.robot.body_frames(q) if frames is None else frames
        start = xpos[self.robot.model.body(spec[0]).id]
        if isinstance(spec[1], str):
            return self._ares_point(spec[1], xpos, q) - start
        return xmat[self.robot.model.body(spec[0]).id] @ np.asarray(spec[1], dtype=float)

    # -------------------------------------------------------------- main entry
    def __call__(self, motion: Motion, smap: SkeletonMap | None = None, *, rate_hz: float | None = None,
                 quality: bool = True, start: int = 0, end: int | None = None) -> Retargeted:
        """Retarget frame indices [start, end) of the clip (the rest pose may come from any frame of
        the whole clip, e.g. CMU BVH frame 0, so cut with start/end rather than ``motion.frames``)."""
        smap = smap or find_map(motion)
        C = smap.to_ares
        Cr = Rotation.from_matrix(C)
        sk = motion.skeleton
        end = motion.frame_count if end is None else end
        if not (0 <= start < end <= motion.frame_count):
            raise ValueError(f"{motion.path}: frame range [{start}, {end}) outside 0..{motion.frame_count}")
        g, p, base, corrections, axes = self._prepare(motion, smap)
        if (start, end) != (0, motion.frame_count):
            g, p = [r[start:end] for r in g], p[start:end]
        n = end - start
        if smap.twist_deg is not None:
            twists = {k: np.radians(v) for k, v in smap.twist_deg.items()}
        elif smap.tune_twist and axes:
            idx = np.unique(np.linspace(0, n - 1, min(n, TWIST_FRAMES)).round().astype(int))
            twists = tune_twists(self, smap, sk, [r[idx] for r in g], base, corrections, axes, Cr)
        else:
            twists = {}
        corrections = self._apply_twists(sk, corrections, axes, twists, C)
        rest = [c * b for c, b in zip(corrections, base)]
        local = self._ares_locals(smap, self._world_targets(smap, sk, g, rest, Cr), n)

        times = np.arange(n) * motion.frame_time
        frames = motion.first_frame + start + np.arange(n)
        q_src, clamped_src = self._angles(local)
        report = self._quality(smap, motion, g, p, C, q_src) if quality else None
        if rate_hz is not None:
            if not (np.isfinite(rate_hz) and rate_hz > 0):
                raise ValueError(f"rate_hz must be positive, got {rate_hz}")
            out_t = np.arange(0.0, times[-1] + 1e-9, 1.0 / rate_hz) if n > 1 else times
            if times[-1] - out_t[-1] > 1e-9:  # always end on the last source frame
                out_t = np.append(out_t, times[-1])
            if n > 1:
                local = {j: Slerp(times, r)(out_t) for j, r in local.items()}
            frames = motion.first_frame + start + np.clip(np.rint(out_t / motion.frame_time).astype(int), 0, n - 1)
            times = out_t
            q, clamped = self._angles(local)
            fps = float(rate_hz)
        else:
            q, clamped, fps = q_src, clamped_src, motion.fps
        counts = {ares.DOF_NAMES[i]: int(c) for i, c in enumerate(clamped.sum(axis=0)) if c}
        return Retargeted(q, times, frames, fps, motion.path, smap.name, clamped.any(axis=1), counts, report)

    def _prepare(self, motion: Motion, smap: SkeletonMap):
        """Heading-removed world rotations and positions, rest base, corrections and bone axes."""
        smap.check_skeleton(motion.skeleton, motion.path)
        sk = motion.skeleton
        C = smap.to_ares
        up = smap.up_vector
        left_src = C[1]  # Ares +y (left) in source coordinates
        g = motion.global_rotations()
        p = motion.joint_positions(g, root=False)
        psi = _heading(p, sk.index(smap.heading[0]), sk.index(smap.heading[1]), left_src, up)
        yaw_off = Rotation.from_rotvec(-psi[:, None] * up)
        g = [yaw_off * r for r in g]
        p = np.stack([yaw_off.apply(p[:, j]) for j in range(len(sk.names))], axis=1)
        base, corrections, axes = self._rest(motion, smap, g, p, left_src, up, C)
        return g, p, base, corrections, axes

    def rest_rotations(self, motion: Motion, smap: SkeletonMap) -> list[Rotation]:
        """World rotation of every source joint at the rest pose this clip is retargeted against
        (aligned, map twists applied; source axes, heading removed). This pose maps to Ares's zero."""
        _, _, base, corrections, axes = self._prepare(motion, smap)
        twists = {k: np.radians(v) for k, v in (smap.twist_deg or {}).items()}
        corrections = self._apply_twists(motion.skeleton, corrections, axes, twists, smap.to_ares)
        return [c * b for c, b in zip(corrections, base)]

    def calibrate(self, motions: list[Motion], smap: SkeletonMap, frames_per_clip: int = 40) -> dict[str, float]:
        """Rest twists (degrees) tuned on frames pooled from several clips of one skeleton: a
        property of the rig, so stored in the map (``twist_deg``) and reused for every clip."""
        if not motions:
            raise ValueError("calibrate needs at least one motion")
        pooled: list[list[Rotation]] = []
        first = None
        for motion in motions:
            g, _, base, corrections, axes = self._prepare(motion, smap)
            if first is None:
                first = (motion.skeleton, base, corrections, axes)
            elif motion.skeleton.names != first[0].names:
                raise ValueError(f"{motion.path}: skeleton differs from {motions[0].path}")
            n = motion.frame_count
            idx = np.unique(np.linspace(0, n - 1, min(n, frames_per_clip)).round().astype(int))
            pooled.append([r[idx] for r in g])
        gs = [Rotation.concatenate([clip[j] for clip in pooled]) for j in range(len(first[0].names))]
        sk, base, corrections, axes = first
        twists = tune_twists(self, smap, sk, gs, base, corrections, axes, Rotation.from_matrix(smap.to_ares))
        return {k: round(float(np.degrees(v)), 2) for k, v in twists.items()}

    def _rest(self, motion: Motion, smap: SkeletonMap, g: list[Rotation], p: np.ndarray, left_src: np.ndarray,
              up: np.ndarray, C: np.ndarray) -> tuple[list[Rotation], list[Rotation], dict[str, np.ndarray]]:
        """Base rest rotations (heading removed), per-joint alignment corrections, and for every
        aligned joint its rest bone direction in Ares axes (the axis its twist is tuned about)."""
        sk = motion.skeleton
        if smap.rest.pose == "frame":
            if smap.rest.frame >= motion.frame_count:
                raise ValueError(f"{motion.path}: map {smap.name} takes frame {smap.rest.frame} as rest, "
                                 f"the clip has {motion.frame_count} frames")
            base = [r[smap.rest.frame] for r in g]
            offsets = sk.offsets if motion.local_translations is None else motion.local_translations[smap.rest.frame]
        else:
            offsets = sk.offsets
            pos0 = np.zeros((1, len(sk.names), 3))
            for j, par in enumerate(sk.parents):
                if par >= 0:
                    pos0[0, j] = pos0[0, par] + offsets[j]
            psi0 = _heading(pos0, sk.index(smap.heading[0]), sk.index(smap.heading[1]), left_src, up)[0]
            base = [Rotation.from_rotvec(-psi0 * up)] * len(sk.names)
        bone_of = {limb.source[0]: limb for limb in smap.limbs if limb.align}
        zero_q = self.robot.zero()
        corrections: list[Rotation] = []
        axes: dict[str, np.ndarray] = {}
        for j, name in enumerate(sk.names):
            par = sk.parents[j]
            corr = corrections[par] if par >= 0 else Rotation.identity()
            limb = bone_of.get(name)
            if limb is not None:
                child = limb.source[1]
                vec = sk.end_sites[j] if child == END else offsets[sk.index(child)]
                if np.linalg.norm(vec) > 1e-9:
                    target = self.ares_bone(limb.ares, zero_q)
                    corr = _min_rotation(base[j].apply(vec), C.T @ target)
                    axes[name] = target / np.linalg.norm(target)
            corrections.append(corr)
        return base, corrections, axes

    def _world_targets(self, smap: SkeletonMap, sk, g: list[Rotation], rest: list[Rotation],
                       Cr: Rotation) -> dict[str, Rotation]:
        """Per map entry, the Ares world rotation its last joint takes: C · (G(t) · G(rest)⁻¹) · Cᵀ."""
        return {e.source: Cr * (g[sk.index(e.source)] * rest[sk.index(e.source)].inv()) * Cr.inv()
                for e in smap.joints}

    def _ares_locals(self, smap: SkeletonMap, targets: dict[str, Rotation], n: int) -> dict[str, Rotation]:
        """Rotation of every Ares joint relative to its parent body, from the world targets."""
        identity = Rotation.from_quat(np.tile([0, 0, 0, 1.0], (n, 1)))
        world: dict[str, Rotation] = {}
        local: dict[str, Rotation] = {}
        chain_of = {j: e for e in smap.joints for j in e.ares}
        for j in ares.JOINTS:
            parent_world = world[self.parent[j]] if self.parent[j] else identity
            entry = chain_of.get(j)
            if entry is None:
                local[j], world[j] = identity, parent_world
            elif j == entry.ares[0]:
                step = Rotation.from_rotvec((parent_world.inv() * targets[entry.source]).as_rotvec() / len(entry.ares))
                w = parent_world
                for member in entry.ares:
                    w = w * step
                    local[member], world[member] = step, w
        return local

    def _excess(self, joint: str, local: Rotation) -> float:
        k = ares.JOINTS.index(joint)
        lo, hi = self.limits[k, :, 0], self.limits[k, :, 1]
        x = euler_xyz_within(local, lo, hi)
        return float((np.maximum(lo - x, 0) + np.maximum(x - hi, 0)).sum())

    def _apply_twists(self, sk, corrections: list[Rotation], axes: dict[str, np.ndarray],
                      twists: dict[str, float], C: np.ndarray) -> list[Rotation]:
        """Corrections with each tuned twist applied; joints without a bone of their own inherit."""
        out: list[Rotation] = []
        for j, name in enumerate(sk.names):
            if name in axes:
                out.append(Rotation.from_rotvec(twists.get(name, 0.0) * (C.T @ axes[name])) * corrections[j])
            elif sk.parents[j] >= 0 and corrections[j] is corrections[sk.parents[j]]:
                out.append(out[sk.parents[j]])  # inherited its parent's correction: inherit the twist too
            else:
                out.append(corrections[j])
        return out

    def _angles(self, local: dict[str, Rotation]) -> tuple[np.ndarray, np.ndarray]:
        """Decomposed, clamped angles (F, 132) and the (F, 132) clamped mask."""
        cols = []
        for k, j in enumerate(ares.JOINTS):
            lo, hi = self.limits[k, :, 0], self.limits[k, :, 1]
            cols.append(euler_xyz_within(local[j], lo, hi))
        raw = np.concatenate(cols, axis=1)
        lim = self.robot.limits
        q = np.clip(raw, lim[:, 0], lim[:, 1])
        return q, np.abs(q - raw) > np.radians(CLAMP_TOLERANCE_DEG)

    def _quality(self, smap: SkeletonMap, motion: Motion, g: list[Rotation], p: np.ndarray, C: np.ndarray,
                 q: np.ndarray) -> QualityReport:
        sk = motion.skeleton
        n = q.shape[0]
        idx = np.unique(np.linspace(0, n - 1, min(n, QUALITY_MAX_FRAMES)).round().astype(int))
        src: dict[str, np.ndarray] = {}
        for limb in smap.limbs:
            a, b = limb.source
            ia = sk.index(a)
            if b == END:
                d = g[ia][idx].apply(np.tile(sk.end_sites[ia], (len(idx), 1)))
            else:
                d = p[idx, sk.index(b)] - p[idx, ia]
            src[limb.name] = d @ C.T
        angles = {limb.name: np.full(len(idx), np.nan) for limb in smap.limbs}
        for row, f in enumerate(idx):
            frames = self.robot.body_frames(q[f])
            for limb in smap.limbs:
                a = self.ares_bone(limb.ares, q[f], frames)
                s = src[limb.name][row]
                na, ns = np.linalg.norm(a), np.linalg.norm(s)
                if na > 1e-9 and ns > 1e-9:
                    angles[limb.name][row] = np.degrees(np.arccos(np.clip(a @ s / (na * ns), -1.0, 1.0)))
        per = {k: float(np.nanmedian(v)) for k, v in angles.items() if np.isfinite(v).any()}
        every = np.concatenate([v[np.isfinite(v)] for v in angles.values()]) if angles else np.array([np.nan])
        return QualityReport(per, float(np.median(every)), float(np.percentile(every, 90)), len(idx), every)


def retarget(motion: Motion, smap: SkeletonMap | None = None, robot: Robot | None = None, **kwargs) -> Retargeted:
    """One-shot :class:`Retargeter` call (build a Retargeter to reuse the robot across clips)."""
    return Retargeter(robot)(motion, smap, **kwargs)
