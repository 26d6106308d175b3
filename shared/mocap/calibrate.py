"""Calibrate a skeleton map's rest twists on real clips and write them into the map file.

Bone directions fix a rig's rest pose only up to a twist about each bone; the twist is a property
of the rig (how its joint frames were set up), so it is tuned once on frames pooled from several
clips (:meth:`Retargeter.calibrate`) and stored as ``twist_deg`` in ``models/skeletons/<map>.json``.

Run: ``python -m shared.mocap.calibrate bandai-namco ../shared/mocap/bandai-namco-1/*.bvh [--max-clips 24]``
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from pathlib import Path

from shared.mocap import read_motion
from shared.mocap.retarget import Retargeter
from shared.mocap.skeletons import SKELETONS_DIR, SkeletonMap


def calibrate_map(name_or_path: str, files: Sequence[str | Path], max_clips: int = 24) -> tuple[Path, dict[str, float]]:
    path = Path(name_or_path)
    if not path.exists():
        path = SKELETONS_DIR / f"{name_or_path}.json"
    smap = SkeletonMap.load(path)
    files = sorted(Path(f) for f in files)
    step = max(1, len(files) // max_clips)
    chosen = files[::step][:max_clips]
    motions = [read_motion(f) for f in chosen]
    twists = Retargeter().calibrate(motions, smap.model_copy(update={"twist_deg": None}))
    data = json.loads(path.read_text(encoding="utf-8"))
    data["twist_deg"] = twists
    data["twist_calibrated_on"] = [f.name for f in chosen]
    path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    return path, twists


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m shared.mocap.calibrate", description=__doc__.split("\n")[0])
    parser.add_argument("map", help="map name in models/skeletons (e.g. bandai-namco) or a path")
    parser.add_argument("files", nargs="+", help="clips of that skeleton (.bvh or .amc)")
    parser.add_argument("--max-clips", type=int, default=24, help="pool at most this many clips, evenly chosen")
    args = parser.parse_args(argv)
    logging.basicConfig(level="WARNING")
    path, twists = calibrate_map(args.map, args.files, args.max_clips)
    print(json.dumps({"map": str(path), "twist_deg": twists}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
