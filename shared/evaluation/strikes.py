"""Finding the punches in human mocap: the method behind the committed ``human_strikes`` segments.

Per hand, from the clip retargeted to Ares (``shared.mocap``) and Ares forward kinematics
(``shared.robot``): ``d(t)`` = the distance fist site → shoulder joint (m; 0.64 m with the arm
straight), ``v(t)`` = its rate of change (m/s, central differences on the clip's own times), and
the arm's direction (fist − shoulder) in the chest frame (``spine_24``; x forward, z up), so a
turned stance still counts as forward. A **punch** is an extension of the arm that

1. peaks at ``d ≥ extended_frac × 0.64 m`` (the arm nearly straight) — a local maximum of d;
2. rises by at least ``min_rise_m`` from its onset, in at most ``max_rise_s``;
3. is fast: the peak of v during the rise is at least ``min_speed_m_s``;
4. does not point down at full extension: the vertical component of the arm's direction in the
   chest frame ≥ ``min_up`` (the fist at most ~12° below the shoulder: rejects the kata's
   down-blocks, gedan-barai, a boxer's body shot below the chest, and arms hanging
   straight). The horizontal direction is not used: rigs disagree on the torso's heading
   (Bandai-Namco's left punches point sideways in Ares's chest frame, its right ones 40–60° to
   the right), so "forward" would reject real punches.

Its **onset** is the last frame before the peak where v ≤ ``onset_frac`` × the rise's peak speed
(or the lowest d before it, if later); its **end** ("full extension") is the first frame where d
has covered ``extension_frac`` of the rise. The segment [onset, end] (file frame numbers,
inclusive) is what ``human_strikes`` labels ``punch``.

Run ``python -m shared.evaluation.strikes`` to print what it finds; ``--write`` rewrites the
segment files in ``models/primitives/segments/human_strikes/``; ``--check`` exits 1 if they differ
from what the method finds (by more than one frame); ``--render DIR`` draws d(t) with the
segments and stick figures of Ares at a few onsets and extensions (PNG), ``--rrd FILE`` logs the
clips with the segments to Rerun for checking by eye.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from shared.evaluation.datasets import HUMAN_STRIKES_DIR, resolve_mocap_root, retarget_file
from shared.robot import Robot

ARM_LENGTH_M = 0.64  # Ares shoulder joint -> fist site, arm straight
CHEST_BODY = "spine_24"
PUNCH_DOFS = ["r_clavicle_x", "r_clavicle_y", "r_clavicle_z", "r_shoulder_x", "r_shoulder_y", "r_shoulder_z",
              "r_elbow_x", "r_elbow_y", "r_elbow_z", "r_wrist_x", "r_wrist_y", "r_wrist_z"]


@dataclass(frozen=True)
class PunchCriteria:
    extended_frac: float = 0.85
    min_rise_m: float = 0.18
    max_rise_s: float = 0.8
    min_speed_m_s: float = 0.8
    min_up: float = -0.2
    onset_frac: float = 0.1
    extension_frac: float = 0.95


@dataclass(frozen=True)
class Clip:
    """A clip of the human_strikes set: file (relative to the mocap root), actor, skeleton map."""

    file: str
    actor: str
    skeleton: str | None = None
    note: str = ""


CLIPS = (
    Clip("bandai-namco-1/dataset-1_punch_normal_001.bvh", "bandai-namco", note="left-hand punches, turned stance"),
    Clip("bandai-namco-1/dataset-1_punch_normal_002.bvh", "bandai-namco", note="right-hand straight punches"),
    Clip("cmu/asfamc/02_05.amc", "cmu-02", note="punch/strike"),
    Clip("cmu/asfamc/135_06.amc", "cmu-135", note="martial arts kata Heian Shodan: punches, blocks, stances"),
    Clip("other/Boxing_Toes.bvh", "boxing-toes", note="a boxer warming up, punching, getting hit"),
)


@dataclass
class ArmTrack:
    distance: np.ndarray  # (F,) m
    speed: np.ndarray  # (F,) m/s
    direction: np.ndarray  # (F, 3) unit, chest frame (x forward, y left, z up)


@dataclass(frozen=True)
class Punch:
    hand: str
    start: int  # index into the clip's frames
    end: int
    peak: int
    peak_speed: float
    rise: float
    forward: float
    up: float


def arm_tracks(q: np.ndarray, times: np.ndarray, robot: Robot | None = None) -> dict[str, ArmTrack]:
    """Per hand ("left", "right"): fist-to-shoulder distance, its speed and direction in the chest frame."""
    robot = robot or Robot.load()
    chest = robot.model.body(CHEST_BODY).id
    shoulders = {"left": robot.model.body("l_shoulder").id, "right": robot.model.body("r_shoulder").id}
    vec = {h: np.zeros((len(q), 3)) for h in shoulders}
    for i, qi in enumerate(q):
        xpos, xmat = robot.body_frames(qi)
        for hand, sid in shoulders.items():
            world = robot.site_position(f"{hand[0]}_fist", qi) - xpos[sid]
            vec[hand][i] = xmat[chest].T @ world
    out = {}
    for hand, v in vec.items():
        d = np.linalg.norm(v, axis=1)
        speed = np.gradient(d, times) if len(times) > 1 else np.zeros_like(d)
        out[hand] = ArmTrack(d, speed, v / np.maximum(d, 1e-9)[:, None])
    return out


def find_punches(track: ArmTrack, times: np.ndarray, hand: str, crit: PunchCriteria = PunchCriteria()) -> list[Punch]:
    d, v = track.distance, track.speed
    n = len(d)
    found: list[Punch] = []
    peaks = [i for i in range(1, n - 1) if d[i] >= crit.extended_frac * ARM_LENGTH_M and d[i] >= d[i - 1] and d[i] > d[i + 1]]
    last_end = -1
    for p in peaks:
        # walk back over the rise: while d keeps falling toward the onset, within max_rise_s
        lo = p
        while lo > 0 and times[p] - times[lo - 1] <= crit.max_rise_s and d[lo - 1] <= d[lo] + 1e-4:
            lo -= 1
        if lo <= last_end:
            continue  # the same extension (a plateau with wiggles)
        rise = d[p] - d[lo]
        top = float(v[lo:p + 1].max())
        if rise < crit.min_rise_m or top < crit.min_speed_m_s:
            continue
        fwd, up = float(track.direction[p, 0]), float(track.direction[p, 2])
        if up < crit.min_up:
            continue
        fastest = lo + int(np.argmax(v[lo:p + 1]))
        slow = lo + np.flatnonzero(v[lo:fastest + 1] <= crit.onset_frac * top)
        onset = int(slow.max()) if slow.size else lo
        target = d[onset] + crit.extension_frac * (d[p] - d[onset])
        end = onset + int(np.flatnonzero(d[onset:p + 1] >= target)[0])
        if end <= onset:
            continue
        found.append(Punch(hand, onset, end, p, top, float(rise), fwd, up))
        last_end = p
    return found


def clip_punches(clip: Clip, root: Path, crit: PunchCriteria = PunchCriteria(), robot: Robot | None = None):
    r = retarget_file(root / clip.file, skeleton=clip.skeleton)
    tracks = arm_tracks(r.q, r.times, robot)
    punches = sorted((p for hand in ("left", "right") for p in find_punches(tracks[hand], r.times, hand, crit)),
                     key=lambda p: p.start)
    return r, tracks, punches


def segment_file(clip: Clip, frames: np.ndarray, punches: Sequence[Punch], crit: PunchCriteria) -> dict:
    """The committed JSON (shared.mocap.segments format): right punches as they are, left ones mirrored."""
    segs = [{"file": clip.file, "start": int(frames[p.start]), "end": int(frames[p.end]), "hand": p.hand,
             "mirror": p.hand == "left", **({"skeleton": clip.skeleton} if clip.skeleton else {}),
             "note": f"peak speed {p.peak_speed:.2f} m/s, rise {p.rise:.2f} m, forward {p.forward:.2f}"}
            for p in punches]
    return {"format": "ares-mocap-segments", "name": "punch",
            "description": f"punch extensions (onset to full extension) in {Path(clip.file).name}: {clip.note}",
            "effector": "r_fist", "dofs": PUNCH_DOFS, "rbf_count": 25, "resample_hz": 1000.0,
            "posture": "mocap_guard", "actor": clip.actor,
            "method": "shared/evaluation/strikes.py " + json.dumps(asdict(crit), separators=(",", ":")),
            "segments": segs}


def segment_path(clip: Clip) -> Path:
    return HUMAN_STRIKES_DIR / f"{Path(clip.file).stem}.json"


def _dump(data: dict) -> str:
    head = {k: v for k, v in data.items() if k != "segments"}
    text = json.dumps(head, indent=1)[:-2] + ',\n "segments": [\n'
    text += ",\n".join("  " + json.dumps(s) for s in data["segments"]) + "\n ]\n}\n"
    return text


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m shared.evaluation.strikes", description=__doc__.split("\n")[0])
    ap.add_argument("--mocap-root", default=None, help="folder with bandai-namco-1/, cmu/, other/")
    ap.add_argument("--write", action="store_true", help="rewrite the committed segment files")
    ap.add_argument("--check", action="store_true", help="exit 1 if the committed files differ by more than a frame")
    ap.add_argument("--render", default=None, metavar="DIR", help="PNG plots and stick figures for checking by eye")
    ap.add_argument("--rrd", default=None, metavar="FILE", help="a Rerun recording of the clips with their segments")
    args = ap.parse_args(argv)
    root = resolve_mocap_root(args.mocap_root)
    crit, robot = PunchCriteria(), Robot.load()
    bad = 0
    results = []
    for clip in CLIPS:
        r, tracks, punches = clip_punches(clip, root, crit, robot)
        results.append((clip, r, tracks, punches))
        data = segment_file(clip, r.frames, punches, crit)
        hands = {h: sum(p.hand == h for p in punches) for h in ("left", "right")}
        print(f"{clip.file}: {len(punches)} punches ({hands['left']} left, {hands['right']} right), "
              f"{sum(p.end - p.start + 1 for p in punches)} of {len(r.frames)} frames")
        path = segment_path(clip)
        if args.write:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(_dump(data), encoding="utf-8")
        if args.check:
            committed = json.loads(path.read_text()) if path.is_file() else {"segments": []}
            a, b = committed["segments"], data["segments"]
            same = len(a) == len(b) and all(x["hand"] == y["hand"] and abs(x["start"] - y["start"]) <= 1
                                            and abs(x["end"] - y["end"]) <= 1 for x, y in zip(a, b))
            if not same:
                print(f"  {path} differs from what the method finds", file=sys.stderr)
                bad += 1
    if args.render:
        from shared.evaluation.plots import render_strikes

        render_strikes(results, Path(args.render), robot)
    if args.rrd:
        from shared.evaluation.plots import strikes_to_rerun

        strikes_to_rerun(results, Path(args.rrd), robot)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
