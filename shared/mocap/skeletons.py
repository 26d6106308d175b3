"""Skeleton maps: how a mocap skeleton's joints drive Ares's joints (data files in models/skeletons/).

A map (JSON, validated here) names the source skeleton's axes (``up``, ``forward``), its rest
pose (``zero`` = all rotations zero, or ``frame`` = a frame of the clip), the two hip joints
that define the heading, and a list of ``joints`` entries: a chain of Ares joints that together
take the world rotation (relative to rest) of one source joint. ``limbs`` pair a source bone
(joint -> child joint, or ``end`` for its end site) with an Ares bone (body -> body or site, or a
direction vector in the body frame); they align the rest pose and feed the quality check.

Usage::

    smap = SkeletonMap.load("models/skeletons/cmu-bvh.json")
    smap = find_map(motion)            # the first map whose joints the skeleton has
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared import ares
from shared.mocap.motion import Motion, Skeleton
from shared.jsonmodel import load_json_model

SKELETONS_DIR = Path(__file__).resolve().parents[2] / "models" / "skeletons"
AXIS_VECTORS = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}
END = "end"


class SkeletonMapError(ValueError):
    """A skeleton map that does not validate or does not fit the skeleton it is used with."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class JointEntry(_Strict):
    ares: list[str] = Field(min_length=1, description="chain of Ares joints (parent first) sharing the rotation")
    source: str = Field(description="source joint whose world rotation the last Ares joint takes")


class Limb(_Strict):
    name: str
    source: tuple[str, str] = Field(description="source joint -> child joint (or 'end' for its end site)")
    ares: tuple[str, str | tuple[float, float, float]] = Field(
        description="Ares body -> body or site, or a direction (x, y, z) in the first body's frame")
    align: bool = Field(default=True, description="rotate the source rest pose so this bone points like Ares's")


class RestPose(_Strict):
    pose: Literal["zero", "frame"] = "zero"
    frame: int = Field(default=0, ge=0, description="frame index (from 0) when pose is 'frame'")


class SkeletonMap(_Strict):
    format: Literal["ares-skeleton-map"] = "ares-skeleton-map"
    name: str
    description: str = ""
    up: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = "+y"
    forward: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = "+z"
    rest: RestPose = Field(default_factory=RestPose)
    heading: tuple[str, str] = Field(description="right hip joint, left hip joint (their line sets the heading)")
    joints: list[JointEntry] = Field(min_length=1)
    limbs: list[Limb] = Field(default_factory=list)
    tune_twist: bool = Field(default=True, description="without twist_deg: search each aligned bone's rest twist per clip")
    twist_deg: dict[str, float] | None = Field(default=None, description="rest twist per aligned source joint, "
                                               "calibrated once per rig (python -m shared.mocap.calibrate)")
    twist_calibrated_on: list[str] = Field(default_factory=list, description="clips twist_deg was tuned on")
    origin: str = Field(default="", exclude=True)

    @model_validator(mode="after")
    def _check(self) -> SkeletonMap:
        if self.up[1] == self.forward[1]:
            raise ValueError(f"up ({self.up}) and forward ({self.forward}) must be different axes")
        seen: set[str] = set()
        order = {j: i for i, j in enumerate(ares.JOINTS)}
        for e in self.joints:
            for j in e.ares:
                if j not in order:
                    raise ValueError(f"joints: {j!r} is not an Ares joint (e.g. 'l_shoulder', 'spine_01')")
                if j in seen:
                    raise ValueError(f"joints: Ares joint {j!r} is driven twice")
                seen.add(j)
        return self

    # ------------------------------------------------------------------ I/O
    @classmethod
    def load(cls, path: str | Path) -> SkeletonMap:
        return load_json_model(cls, path, SkeletonMapError, extra={"origin": str(Path(path))})

    # ------------------------------------------------------------------ geometry
    @property
    def to_ares(self) -> np.ndarray:
        """(3, 3) rotation taking source world coordinates to Ares's (forward -> +x, left -> +y, up -> +z)."""
        u = np.array(AXIS_VECTORS[self.up], dtype=float)
        f = np.array(AXIS_VECTORS[self.forward], dtype=float)
        return np.stack([f, np.cross(u, f), u])

    @property
    def up_vector(self) -> np.ndarray:
        return np.array(AXIS_VECTORS[self.up], dtype=float)

    def source_joints(self) -> set[str]:
        names = {e.source for e in self.joints} | set(self.heading)
        names |= {n for limb in self.limbs for n in limb.source if n != END}
        return names

    def check_skeleton(self, skeleton: Skeleton, path: str = "") -> None:
        missing = sorted(self.source_joints() - set(skeleton.names))
        if missing:
            raise SkeletonMapError(f"skeleton map {self.name} ({self.origin}) does not fit {path or 'this skeleton'}: "
                                   f"no joints {', '.join(missing)}")
        for limb in self.limbs:
            a, b = limb.source
            ia = skeleton.index(a)
            if b == END:
                if ia not in skeleton.end_sites:
                    raise SkeletonMapError(f"skeleton map {self.name}: limb {limb.name}: {a} has no end site")
            elif skeleton.parents[skeleton.index(b)] != ia and limb.align:
                raise SkeletonMapError(f"skeleton map {self.name}: limb {limb.name}: {b} is not a child of {a} "
                                       f"(set align false to use it for the quality check only)")


def available_maps(directory: Path = SKELETONS_DIR) -> list[SkeletonMap]:
    return [SkeletonMap.load(p) for p in sorted(directory.glob("*.json"))]


def find_map(motion: Motion, directory: Path = SKELETONS_DIR) -> SkeletonMap:
    """The map whose source joints all exist in the motion's skeleton (most specific first)."""
    names = set(motion.skeleton.names)
    fits = [m for m in available_maps(directory) if m.source_joints() <= names]
    if not fits:
        raise SkeletonMapError(f"{motion.path}: no skeleton map in {directory} fits its joints "
                               f"({', '.join(motion.skeleton.names[:8])}, ...); write one (see docs/mocap.md)")
    return max(fits, key=lambda m: len(m.source_joints()))


def resolve_map(spec: str | None, motion: Motion) -> SkeletonMap:
    """``None`` -> :func:`find_map`; a path to a JSON file; or a map name in models/skeletons/."""
    if spec is None:
        return find_map(motion)
    path = Path(spec)
    if not path.exists():
        path = SKELETONS_DIR / f"{spec}.json"
    if not path.exists():
        known = ", ".join(p.stem for p in sorted(SKELETONS_DIR.glob("*.json")))
        raise SkeletonMapError(f"unknown skeleton map {spec!r} (known: {known})")
    return SkeletonMap.load(path)
