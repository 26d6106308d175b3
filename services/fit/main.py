"""``ares fit``: build a primitive file from segments of human mocap files (``shared.mocap.segments``).

Reads a segment file (mocap file + frame range per exemplar, adverbs given or taken from the
effector's end position), retargets and encodes each segment, and writes the primitive JSON.
Prints one JSON summary (exemplars, adverb ranges, RBF fit error) on stdout.

Run: ``ares fit models/primitives/segments/punch.json [--mocap DIR] [--output punch.primitive.json]``
(``--mocap`` defaults to ``$ARES_MOCAP_DIR``, else ``../shared/mocap`` beside the repository.)
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared import rbf
from shared.ares import DOF_NAMES
from shared.config import load_config
from shared.decisions import UnstableDecisionError
from shared.mocap import MocapFormatError, mocap_dir
from shared.mocap.retarget import Retargeter
from shared.mocap.segments import SegmentFile, SegmentFileError, cut_segment, fit_primitive
from shared.mocap.skeletons import SkeletonMapError


@dataclass
class FitConfig:
    """Build a primitive file from segments of human motion capture.

    The segment file names, per exemplar, a mocap file and a frame range, and either the adverbs
    or an effector whose end position becomes them (see shared/mocap/segments.py). Each segment is
    retargeted to Ares, encoded as RBF coefficients, and the primitive is written as JSON; one
    JSON summary (exemplars, adverb ranges, RBF fit error) goes to stdout.

    examples:
      ares fit models/primitives/segments/punch.json
      ares fit segments.json --mocap /data/mocap --output models/primitives/punch.json
    """

    segments: str = field(metadata={"help": "segment file (JSON), e.g. models/primitives/segments/punch.json",
                                    "positional": True})
    mocap: str | None = field(default=None, metadata={
        "help": "folder that relative segment paths start from (default: $ARES_MOCAP_DIR, else ../shared/mocap)",
        "metavar": "DIR"})
    output: str | None = field(default=None, metadata={
        "help": "primitive file to write (default: <segments dir>/<name>.primitive.json)", "metavar": "FILE"})


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(FitConfig, argv, prog="ares fit")
    logging.basicConfig(level="WARNING")
    segments = Path(cfg.segments)
    mocap = Path(cfg.mocap) if cfg.mocap else mocap_dir()
    try:
        spec = SegmentFile.load(segments)
        rt = Retargeter()
        primitive = fit_primitive(spec, mocap, rt)
    except (SegmentFileError, MocapFormatError, SkeletonMapError, UnstableDecisionError, FileNotFoundError) as exc:
        print(f"ares fit: {exc}", file=sys.stderr)
        return 2
    out = Path(cfg.output) if cfg.output else segments.with_name(f"{spec.name}.primitive.json")
    primitive.save(out)
    # fit error of each exemplar against its retargeted segment (eqs. 1-6 are least squares)
    errors = []
    for i, seg in enumerate(spec.segments):
        q, times, _, _ = cut_segment(seg, spec, mocap, rt, where=f"segments.{i}")
        target = q[:, [DOF_NAMES.index(d) for d in spec.dofs]]
        fitted = primitive.exemplar_trajectory(i, rbf.normalize_time(times))
        errors.append(float(np.mean((fitted - target) ** 2)))
    print(json.dumps({"primitive": primitive.name, "file": str(out), "exemplars": len(primitive.exemplars),
                      "adverbs": {a.name: [round(a.min, 4), round(a.max, 4)] for a in primitive.adverbs},
                      "durations_s": [e.duration_s for e in primitive.exemplars],
                      "rbf_mse_max_rad2": max(errors)}))
    return 0
