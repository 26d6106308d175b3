"""Human motion capture: BVH and ASF/AMC readers, skeleton maps, retargeting to Ares, quality check.

The mocap databases are read in place, never copied: from ``$ARES_MOCAP_DIR`` if set, else
``../shared/mocap`` beside the repository (:func:`mocap_dir`). Every reader takes any path.

Usage::

    from shared.mocap import mocap_dir, read_motion
    motion = read_motion(mocap_dir() / "cmu/asfamc/02_05.amc")   # finds 02.asf beside it
"""

from __future__ import annotations

import os
from pathlib import Path

from shared.mocap.asfamc import CMU_FPS, find_asf, read_amc, read_asf
from shared.mocap.bvh import read_bvh
from shared.mocap.motion import MocapFormatError, Motion, Skeleton

__all__ = ["MocapFormatError", "Motion", "Skeleton", "mocap_dir", "read_motion", "read_bvh", "read_asf", "read_amc",
           "find_asf"]

MOCAP_DIR_ENV = "ARES_MOCAP_DIR"
#: Where the mocap databases are when ``$ARES_MOCAP_DIR`` is unset: ``../shared/mocap`` beside the repo.
DEFAULT_MOCAP_DIR = Path(__file__).resolve().parents[3] / "shared" / "mocap"


def mocap_dir() -> Path:
    """The root of the mocap databases: ``$ARES_MOCAP_DIR`` if set (and not empty), else ``DEFAULT_MOCAP_DIR``."""
    override = os.environ.get(MOCAP_DIR_ENV, "")
    return Path(override).expanduser() if override else DEFAULT_MOCAP_DIR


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
