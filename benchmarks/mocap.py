"""Retarget figures per dataset of the mocap folder: limb-direction error and clamp rate.

For every clip: read, retarget to Ares with the dataset's skeleton map (calibrated rest twists),
then compare each limb's direction with Ares's forward kinematics on up to 600 frames per clip.
The mocap folder is ``--mocap``, else ``$ARES_MOCAP_DIR``, else ``../shared/mocap``.

Keys of the JSON object (the last line printed):

* ``benchmark``: "mocap".
* ``datasets``: per dataset (``bandai-namco-1``, ``cmu-asfamc``, ``cmu-bvh``, ``boxing-toes``):
  ``clips`` and ``frames`` retargeted, the skeleton ``map``; ``median_deg``, ``mean_deg``,
  ``p90_deg`` over every (limb, checked frame) angle between the source bone and Ares's bone;
  ``worst_clip`` (by median, then mean) with its ``worst_clip_median_deg`` / ``worst_clip_mean_deg``;
  ``clamp_rate``: fraction of frames where some DOF was moved by more than 1° to its limit;
  ``clamped_dof_frames_rate``: fraction of (frame, DOF) pairs so clamped; ``seconds`` taken;
  ``meets_target``: median_deg ≤ 10.
* ``target_median_deg`` (10), ``all_meet_target``; ``mocap``: the folder read.
* ``quick``: true for ``--quick`` (the first clip of each dataset only: a smoke test).

Run: ``.venv/bin/python benchmarks/mocap.py [--mocap DIR] [--every N] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.mocap import mocap_dir, read_motion  # noqa: E402
from shared.mocap.retarget import TARGET_MEDIAN_DEG, Retargeter  # noqa: E402

DATASETS = {
    "bandai-namco-1": "bandai-namco-1/*.bvh",
    "cmu-asfamc": "cmu/asfamc/*.amc",
    "cmu-bvh": "cmu/bvh/*.bvh",
    "boxing-toes": "other/Boxing_Toes.bvh",
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mocap", type=Path, default=None, help="mocap root (default $ARES_MOCAP_DIR or ../shared/mocap)")
    parser.add_argument("--every", type=int, default=1, help="use every N-th clip of each dataset")
    parser.add_argument("--quick", action="store_true", help="the first clip of each dataset (smoke test)")
    args = parser.parse_args(argv)
    root = args.mocap or mocap_dir()
    logging.basicConfig(level="ERROR")
    rt = Retargeter()
    out: dict = {"benchmark": "mocap", "mocap": str(root), "target_median_deg": TARGET_MEDIAN_DEG, "datasets": {}}
    for name, pattern in DATASETS.items():
        files = sorted(root.glob(pattern))[:: args.every][: 1 if args.quick else None]
        if not files:
            raise SystemExit(f"benchmarks/mocap.py: no {pattern} in {root} (set --mocap or ARES_MOCAP_DIR)")
        angles, clamped, frames, clip_medians, t0 = [], 0, 0, {}, time.perf_counter()
        dof_clamps = 0
        for f in files:
            r = rt(read_motion(f))
            angles.append(r.quality.angles)
            clamped += int(r.clamped.sum())
            dof_clamps += sum(r.clamp_counts.values())
            frames += r.frame_count
            clip_medians[f.name] = (r.quality.median_deg, float(np.mean(r.quality.angles)))
        every = np.concatenate(angles)
        worst = max(clip_medians, key=clip_medians.get)
        out["datasets"][name] = {
            "clips": len(files), "frames": frames, "map": r.map_name,
            "median_deg": round(float(np.median(every)), 3),
            "mean_deg": round(float(np.mean(every)), 3),
            "p90_deg": round(float(np.percentile(every, 90)), 3),
            "worst_clip": worst, "worst_clip_median_deg": round(clip_medians[worst][0], 3),
            "worst_clip_mean_deg": round(clip_medians[worst][1], 3),
            "clamp_rate": round(clamped / frames, 4),
            "clamped_dof_frames_rate": round(dof_clamps / (frames * 132), 5),
            "seconds": round(time.perf_counter() - t0, 1),
            "meets_target": bool(np.median(every) <= TARGET_MEDIAN_DEG),
        }
        print(name, json.dumps(out["datasets"][name]), file=sys.stderr)
    out["all_meet_target"] = all(d["meets_target"] for d in out["datasets"].values())
    out["quick"] = args.quick
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
