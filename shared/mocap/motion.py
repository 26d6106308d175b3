"""The one in-memory form of a mocap clip, whatever file it came from (BVH or ASF/AMC).

A :class:`Skeleton` is a tree of joints; joint ``j`` sits at ``offsets[j]`` in its parent's frame
and its rotation moves everything below it (the BVH convention; ASF bones are converted to it).
A :class:`Motion` holds, per frame, every joint's local rotation relative to its parent (as unit
quaternions, scipy's x-y-z-w order) and the root translation, in the file's own units and axes.

Usage::

    motion = read_bvh("clip.bvh")
    g = motion.global_rotations()          # list of scipy Rotation, one (frames,) stack per joint
    p = motion.joint_positions()           # (frames, joints, 3) in file units
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation


class MocapFormatError(ValueError):
    """A mocap file that is corrupt, truncated or inconsistent; the message names file, line and reason."""

    def __init__(self, path: str | Path, line: int | None, reason: str) -> None:
        self.path = str(path)
        self.line = line
        self.reason = reason
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {reason}")


@dataclass
class Skeleton:
    """Joint names, parent indices (-1 for the root, parents before children) and rest offsets."""

    names: list[str]
    parents: np.ndarray  # (J,) int
    offsets: np.ndarray  # (J, 3) joint position in the parent frame, file units
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)  # joint -> (3,) tip offset

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        n = len(self.names)
        if self.parents.shape != (n,) or self.offsets.shape != (n, 3):
            raise ValueError(f"skeleton of {n} joints has parents {self.parents.shape}, offsets {self.offsets.shape}")
        for j, p in enumerate(self.parents):
            if p >= j:
                raise ValueError(f"joint {self.names[j]!r}: parent index {p} must come before it")

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"skeleton has no joint {name!r} (joints: {', '.join(self.names)})") from None

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]


@dataclass
class Motion:
    """A clip: skeleton, local rotations (F, J, 4) quaternions xyzw, root translation (F, 3)."""

    skeleton: Skeleton
    frame_time: float  # seconds per frame
    local_quats: np.ndarray  # (F, J, 4)
    root_positions: np.ndarray  # (F, 3)
    path: str = ""
    first_frame: int = 0  # number of the first frame in the file (AMC counts from 1)
    local_translations: np.ndarray | None = None  # (F, J, 3) when joints carry position channels
    length_unit_m: float | None = None  # metres per file unit, when the file says so

    def __post_init__(self) -> None:
        f, j = self.local_quats.shape[:2]
        if self.local_quats.shape != (f, j, 4) or j != len(self.skeleton.names):
            raise ValueError(f"local_quats shape {self.local_quats.shape} does not fit {len(self.skeleton.names)} joints")
        if self.root_positions.shape != (f, 3):
            raise ValueError(f"root_positions shape {self.root_positions.shape}, expected ({f}, 3)")
        if self.local_translations is not None and self.local_translations.shape != (f, j, 3):
            raise ValueError(f"local_translations shape {self.local_translations.shape}, expected ({f}, {j}, 3)")

    @property
    def frame_count(self) -> int:
        return int(self.local_quats.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def name(self) -> str:
        return Path(self.path).name

    def frames(self, start: int = 0, end: int | None = None) -> Motion:
        """The sub-clip of frame indices [start, end) (indices from 0, not file frame numbers)."""
        end = self.frame_count if end is None else end
        if not (0 <= start < end <= self.frame_count):
            raise ValueError(f"{self.name}: frame range [{start}, {end}) outside 0..{self.frame_count}")
        sl = slice(start, end)
        return Motion(self.skeleton, self.frame_time, self.local_quats[sl], self.root_positions[sl], self.path,
                      self.first_frame + start,
                      None if self.local_translations is None else self.local_translations[sl], self.length_unit_m)

    def global_rotations(self) -> list[Rotation]:
        """World rotation of every joint, one Rotation stack of length F per joint."""
        out: list[Rotation] = []
        for j, p in enumerate(self.skeleton.parents):
            local = Rotation.from_quat(self.local_quats[:, j])
            out.append(local if p < 0 else out[p] * local)
        return out

    def joint_positions(self, rotations: list[Rotation] | None = None, *, root: bool = True) -> np.ndarray:
        """(F, J, 3) world joint positions in file units (root translation included if ``root``)."""
        g = self.global_rotations() if rotations is None else rotations
        f, n = self.frame_count, len(self.skeleton.names)
        pos = np.zeros((f, n, 3))
        for j, p in enumerate(self.skeleton.parents):
            if p < 0:
                pos[:, j] = self.root_positions if root else 0.0
                continue
            off = self.skeleton.offsets[j] if self.local_translations is None else self.local_translations[:, j]
            pos[:, j] = pos[:, p] + g[p].apply(np.array(np.broadcast_to(off, (f, 3))))
        return pos
