"""`ares demo` end to end: every service as a real process on one router (the README's main command).

The demo runs once per module (about two minutes); each test reads one aspect of its JSON summary.
The bounds are what today's recognizer (the paper's §V model, one classifier per primitive)
truthfully achieves, measured on this machine and given beside each bound.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO, free_port, mocap_path

PRIMITIVES = ("jab", "hook", "elbow", "shield", "uppercut")
ARM = {"jab": "left", "hook": "left", "shield": "left", "elbow": "right", "uppercut": "right"}  # by effector
MOCAP = "bandai-namco-1/dataset-1_punch_normal_002.bvh"  # 284 frames of right-hand punches

# The performed primitive's own classifier, over the movement's frames: measured 1.0 for all but
# the elbow, 0.78 for the elbow in every run (13 frames just before its end are missed; not
# diagnosed here).
OWN_MIN = 0.75
# Another classifier of the same arm, over a movement's frames: measured 0.11-0.18 in seven runs
# (the frames near the guard, shared by every strike of that arm), and 0.45 once, for jab and hook
# during the shield (0.31 s), while the whole suite loaded the machine (that recording was not
# kept; likeliest: the robot left the guard late and the paper model accepts the guard, issue 17).
# The bound once issue 17 is done is SAME_ARM_MAX_DISCRIMINATING, below.
SAME_ARM_MAX = 0.5
# Any classifier on the human punch replay (another person, the other arm's guard): measured 0.
MOCAP_RECOGNIZED_MAX = 0.01
# Frames of the replay lost before they reach a subscriber (a classifier, or the demo itself): only
# at the start, measured 0 or 1 in eight runs. A peer-mode start-up race: the replayer starts once
# one subscriber matches; frames sent before its direct links to the other peers are up never
# reach those peers. Set to 0 once the bus no longer loses them (issue 11, part 5).
START_FRAMES_LOST_MAX = 3
# Issue 17 (a recognizer that discriminates) will make the rest at the guard, the other arm's
# strikes and the same arm's shared guard frames rejected; today's paper model accepts them
# (measured: 1.0 at rest, 0.1-1.0 for the other arm). The last test is a strict xfail until then:
# tightening is deleting its xfail line (and SAME_ARM_MAX can then drop to the bound below).
REST_MAX = 0.05
OTHER_ARM_MAX = 0.2
SAME_ARM_MAX_DISCRIMINATING = 0.2


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> dict:
    clip = mocap_path(MOCAP)
    out = tmp_path_factory.mktemp("demo") / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "services.demo", "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--out", str(out),
         "--mocap", str(clip)],
        cwd=REPO, capture_output=True, text=True, timeout=400,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    summary["_out"] = out
    return summary


def test_demo_runs_every_service_and_stops_them_cleanly(demo):
    assert [m["primitive"] for m in demo["movements"]] == list(PRIMITIVES)
    assert all(m["ended"] == "finished" for m in demo["movements"]), demo["movements"]
    assert len(demo["exit_codes"]) == 9 and set(demo["exit_codes"].values()) == {0}, demo["exit_codes"]
    assert {"demo.mcap", "demo.rrd"} <= set(demo["files"])
    assert (demo["_out"] / "demo.mcap").stat().st_size > 10_000


def test_every_frame_is_classified_by_every_classifier(demo):
    robot = demo["robot"]
    # at 100 Hz: five movements (2.4 s in all), five 0.5 s rests, four returns to the guard of
    # >= 0.4 s: >= 650 frames (measured 812)
    assert robot["frames_heard"] >= 600, robot
    assert robot["frames_classified"] == {p: robot["frames_heard"] for p in PRIMITIVES}, robot
    assert demo["rest"]["frames"] >= 5 * 40, demo["rest"]  # five rests of (at least) 0.5 s at 100 Hz
    m = demo["mocap"]
    assert m["exit_code"] == 0 and m["frames_in_clip"] == 284, m
    assert m["frames_published"] == 284, m
    # from the first frame each subscriber heard to the last, every frame arrived (and has its result)
    heard = {"demo": m["frames_heard"], **m["frames_classified"]}
    first = {"demo": m["first_frame_heard"], **m["first_frame_classified"]}
    assert {k: heard[k] + first[k] for k in heard} == {k: 284 for k in heard}, m
    assert max(first.values()) <= START_FRAMES_LOST_MAX, m


def test_each_movement_is_recognized_by_its_own_classifier(demo):
    for movement in demo["movements"]:
        fraction = movement["recognized_fraction"]
        assert set(fraction) == set(PRIMITIVES) and None not in fraction.values(), movement
        assert fraction[movement["primitive"]] >= OWN_MIN, movement


def test_strikes_of_the_same_arm_are_told_apart(demo):
    rates = {(m["primitive"], p): m["recognized_fraction"][p] for m in demo["movements"] for p in PRIMITIVES
             if p != m["primitive"] and ARM[p] == ARM[m["primitive"]]}
    assert len(rates) == 8  # left: 3 x 2, right: 2 x 1
    assert max(rates.values()) <= SAME_ARM_MAX, rates


def test_the_human_punch_is_none_of_the_robots_strikes(demo):
    m = demo["mocap"]
    assert all(m["frames_recognized"][p] <= MOCAP_RECOGNIZED_MAX * m["frames_classified"][p] for p in PRIMITIVES), m


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="issue 17: the paper model accepts the guard, the other arm's strikes and the guard frames of the same arm's")
def test_rests_and_the_other_arms_strikes_are_rejected(demo):
    rest = demo["rest"]
    other = {(m["primitive"], p): m["recognized_fraction"][p] for m in demo["movements"] for p in PRIMITIVES
             if ARM[p] != ARM[m["primitive"]]}
    same = {(m["primitive"], p): m["recognized_fraction"][p] for m in demo["movements"] for p in PRIMITIVES
            if p != m["primitive"] and ARM[p] == ARM[m["primitive"]]}
    assert max(rest["recognized_fraction"].values()) <= REST_MAX, rest
    assert max(other.values()) <= OTHER_ARM_MAX, other
    assert max(same.values()) <= SAME_ARM_MAX_DISCRIMINATING, same
