"""Human motion capture: BVH and ASF/AMC readers, skeleton maps, retargeting to Ares, quality check.

Usage::

    from shared.mocap import read_motion
    motion = read_motion("../shared/mocap/cmu/asfamc/02_05.amc")   # finds 02.asf beside it
"""

from __future__ import annotations

from pathlib import Path

from shared.mocap.asfamc import CMU_FPS, find_asf, read_amc, read_asf
from shared.mocap.bvh import read_bvh
from shared.mocap.motion import MocapFormatError, Motion, Skeleton

__all__ = ["MocapFormatError", "Motion", "Skeleton", "read_motion", "read_bvh", "read_asf", "read_amc", "find_asf"]


def read_motion(path: str | Path, *, asf: str | Path | None = None, fps: float | None = None) -> Motion:
    """Read a ``.bvh`` or ``.amc`` file (the ``.asf`` is found beside an AMC unless given)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        motion = read_bvh(path)
        if fps is not None:
            motion.frame_time = 1.0 / fps
        return motion
    if suffix == ".amc":
        skeleton = read_asf(asf if asf is not None else find_asf(path))
        return read_amc(path, skeleton, fps=fps or CMU_FPS)
    raise MocapFormatError(path, None, f"unknown mocap format {suffix!r} (expected .bvh or .amc)")
