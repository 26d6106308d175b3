"""Primitives from human movement: segment files (mocap file + frame range per exemplar) and the fit.

A segment file (JSON, validated here) names the primitive, the Ares DOFs it uses, the effector
site and the segments. Each segment is retargeted to Ares (optionally resampled, optionally
mirrored left<->right), its DOF trajectories are encoded with eqs. 1-6 (``shared.rbf``), and its
adverbs are either given or taken from the effector's position at the segment's last frame
(Ares forward kinematics, metres). Paths are relative to a mocap root (``../shared/mocap``).

Usage::

    spec = SegmentFile.load("models/primitives/segments/punch.json")
    primitive = fit_primitive(spec, mocap_root)     # shared.primitive.Primitive
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared import ares, rbf
from shared.decisions import stable_round
from shared.mocap import read_motion
from shared.mocap.retarget import Retargeter
from shared.mocap.skeletons import resolve_map
from shared.jsonmodel import load_json_model
from shared.primitive import NAME_PATTERN, Adverb, Exemplar, Precondition, Primitive

EFFECTOR_ADVERBS = ("target_x", "target_y", "target_z")
# Effector end positions differ between CPUs by ~1e-15 m (the retargeter's numpy arithmetic);
# rounding them to the µm is robust to 1e-12 m, and raises for one value in 5e5 (with the
# default 1e-9 margin it would be one in 500: a few percent of segment files).
ADVERB_ROUNDING_MARGIN_M = 1e-12


class SegmentFileError(ValueError):
    """A segment file that does not validate, or a segment that cannot be cut from its file."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Segment(_Strict):
    file: str = Field(description="mocap file, relative to the mocap root (or absolute)")
    start: int = Field(description="first frame (file numbering)")
    end: int = Field(description="last frame, inclusive")
    adverbs: list[float] | None = Field(default=None, description="adverb values; default: effector end position")
    mirror: bool = Field(default=False, description="swap left and right (a left punch becomes a right one)")
    skeleton: str | None = Field(default=None, description="skeleton map (default: found from joint names)")
    hand: Literal["left", "right"] | None = Field(
        default=None, description="the hand that strikes, as performed (before any mirror); default: the "
                                  "effector's side, or the other side when mirrored")
    note: str = ""

    @model_validator(mode="after")
    def _range(self) -> Segment:
        if self.end <= self.start:
            raise ValueError(f"end ({self.end}) must be after start ({self.start})")
        return self


class SegmentFile(_Strict):
    format: Literal["ares-mocap-segments"] = "ares-mocap-segments"
    name: str = Field(pattern=NAME_PATTERN)
    description: str = ""
    effector: str = Field(description="Ares site whose end position gives the adverbs, e.g. r_fist")
    dofs: list[str] = Field(min_length=1)
    rbf_count: int = Field(default=rbf.DEFAULT_RBF_COUNT, ge=2)
    resample_hz: float | None = Field(default=120.0, gt=0, description="retarget each segment at this rate")
    adverb_names: list[str] = Field(default_factory=lambda: list(EFFECTOR_ADVERBS))
    posture: str = Field(default="mocap_start", pattern=NAME_PATTERN, description="precondition posture name")
    actor: str = Field(default="", description="who performed the segments (for leave-one-actor-out evaluation)")
    method: str = Field(default="", description="how the frame ranges were found")
    segments: list[Segment] = Field(min_length=2)

    @model_validator(mode="after")
    def _check(self) -> SegmentFile:
        unknown = [d for d in self.dofs if d not in ares.DOF_NAMES]
        if unknown:
            raise ValueError(f"dofs: not Ares DOFs: {unknown}")
        for i, seg in enumerate(self.segments):
            if seg.adverbs is not None and len(seg.adverbs) != len(self.adverb_names):
                raise ValueError(f"segments.{i}.adverbs: {len(seg.adverbs)} values for adverbs {self.adverb_names}")
            if seg.adverbs is None and self.adverb_names != list(EFFECTOR_ADVERBS):
                raise ValueError(f"segments.{i}: adverbs must be given when adverb_names are not {list(EFFECTOR_ADVERBS)}")
        return self

    @classmethod
    def load(cls, path: str | Path) -> SegmentFile:
        return load_json_model(cls, path, SegmentFileError)

    def hand(self, seg: Segment) -> str:
        """The hand that performs ``seg`` in its file ("left"/"right"; "" if the effector has no side)."""
        if seg.hand is not None:
            return seg.hand
        side = {"l": "left", "r": "right"}.get(self.effector[:1]) if self.effector[1:2] == "_" else None
        if side is None:
            return ""
        return {"left": "right", "right": "left"}[side] if seg.mirror else side


def mirror_q(q: np.ndarray) -> np.ndarray:
    """Ares joint angles (..., 132) mirrored through the x-z plane: left <-> right, x and z negated."""
    q = np.asarray(q)
    out = np.empty_like(q)
    index = {n: i for i, n in enumerate(ares.DOF_NAMES)}
    for i, name in enumerate(ares.DOF_NAMES):
        other = name
        if name.startswith("l_"):
            other = "r_" + name[2:]
        elif name.startswith("r_"):
            other = "l_" + name[2:]
        sign = 1.0 if name.endswith("_y") else -1.0
        out[..., index[other]] = sign * q[..., i]
    return out


def cut_segment(seg: Segment, spec: SegmentFile, root: Path, rt: Retargeter,
                where: str = "") -> tuple[np.ndarray, np.ndarray, float, str]:
    """Retargeted Ares angles (n, 132) of one segment, their times (s), its duration (s) and a source string."""
    path = Path(seg.file) if Path(seg.file).is_absolute() else root / seg.file
    motion = read_motion(path)
    first, last = motion.first_frame, motion.first_frame + motion.frame_count - 1
    if not (first <= seg.start < seg.end <= last):
        raise SegmentFileError(f"{where}: frames {seg.start}..{seg.end} outside {path.name}'s {first}..{last}")
    result = rt(motion, resolve_map(seg.skeleton, motion), rate_hz=spec.resample_hz, quality=False,
                start=seg.start - first, end=seg.end - first + 1)
    q = mirror_q(result.q) if seg.mirror else result.q
    duration = (seg.end - seg.start) * motion.frame_time
    source = f"{Path(seg.file).as_posix()} frames {seg.start}-{seg.end}" + (" mirrored" if seg.mirror else "")
    return q, result.times, duration, source


def fit_primitive(spec: SegmentFile, root: str | Path, rt: Retargeter | None = None) -> Primitive:
    """Fit a primitive: one exemplar per segment (eqs. 1-6), adverbs given or from the effector."""
    rt = rt or Retargeter()
    root = Path(root)
    cols = np.array([ares.DOF_NAMES.index(d) for d in spec.dofs])
    exemplars, starts = [], []
    for i, seg in enumerate(spec.segments):
        q, times, duration, source = cut_segment(seg, spec, root, rt, where=f"segments.{i}")
        where = f"segments.{i} ({source})"
        if seg.adverbs is not None:
            adverbs = list(seg.adverbs)
        else:  # rounded to the µm; a value on a rounding boundary raises (give the adverbs explicitly)
            adverbs = [stable_round(v, 6, f"{where}: {name} of {spec.effector} (m); give the segment's adverbs "
                                         f"explicitly", margin=ADVERB_ROUNDING_MARGIN_M)
                       for name, v in zip(spec.adverb_names, rt.robot.site_position(spec.effector, q[-1]))]
        t = rbf.normalize_time(times)
        coeffs = rbf.fit_coefficients(t, q[:, cols], spec.rbf_count)
        exemplars.append(Exemplar(adverbs=adverbs, duration_s=stable_round(duration, 6, f"{where}: duration (s)"),
                                  coefficients=np.round(coeffs, 9).tolist(), source=source))
        starts.append(q[0, cols])
    points = np.array([e.adverbs for e in exemplars])
    adverbs = [Adverb(name=n, min=float(points[:, k].min()), max=float(points[:, k].max()),
                      unit="m" if n in EFFECTOR_ADVERBS else "")
               for k, n in enumerate(spec.adverb_names)]
    starts = np.array(starts)
    mean = starts.mean(axis=0)
    tolerance = float(np.abs(starts - mean).max()) + 0.05
    # Angles, kept unrounded: Primitive.differences compares them within 1e-6 rad, so nothing
    # here is a rounding decision that another CPU could take the other way.
    precondition = Precondition(posture=spec.posture, joints={d: float(v) for d, v in zip(spec.dofs, mean)},
                                tolerance_rad=tolerance)
    return Primitive(name=spec.name, description=spec.description or f"fitted from mocap segments ({len(exemplars)})",
                     dofs=list(spec.dofs), rbf_count=spec.rbf_count, effector=spec.effector, adverbs=adverbs,
                     exemplars=exemplars, precondition=precondition)
