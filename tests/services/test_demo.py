"""`ares demo` end to end: every service as a real process on one router (the README's main command).

The demo runs once per module (about two minutes); each test reads one aspect of its JSON summary.
The bounds are what the default recognizer (the tracking model, one classifier process hosting the
five primitives, the simulator in lockstep with the controller) truthfully achieves, measured on
this machine and given beside each bound. In lockstep the robot's frames, and so the decisions, do
not depend on the machine's load.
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

# The performed primitive, over the movement's frames: measured 0.93-0.95 (the first two or three
# frames of a movement are the guard itself and never labelled: docs/recognition.md). The paper
# model gave 1.0, and 0.78 for the elbow.
OWN_MIN = 0.85
# Another primitive of the same arm, over a movement's frames: measured 0 (the paper model: 0.11-0.45).
SAME_ARM_MAX = 0.05
# Any primitive on the human punch replay (another person, the other arm's guard): measured 0.
MOCAP_RECOGNIZED_MAX = 0.01
# Frames of the replay lost before they reach a subscriber (a classifier, or the demo itself): only
# at the start, measured 0 or 1 (the demo's own subscriber, once in three runs here). A peer-mode
# start-up race: the replayer starts once one subscriber matches; frames sent before its direct
# links to the other peers are up never reach those peers. Set to 0 once the bus no longer loses
# them (issue 11, part 5).
START_FRAMES_LOST_MAX = 3
# The rest at the guard and the other arm's strikes: measured 0 at rest and 0 for the other arm
# (the paper model accepted them: 1.0 at rest, 0.1-1.0 for the other arm, issue 17).
REST_MAX = 0.05
OTHER_ARM_MAX = 0.05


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
    # recorder, simulator, controller, the one classifier process, the replayer
    assert len(demo["exit_codes"]) == 5 and set(demo["exit_codes"].values()) == {0}, demo["exit_codes"]
    assert demo["model"] == "tracking" and demo["results_lost"] == 0
    assert {"demo.mcap", "demo.rrd"} <= set(demo["files"])
    assert (demo["_out"] / "demo.mcap").stat().st_size > 10_000


def test_the_recordings_hold_the_batches_not_the_per_primitive_results_and_rerun_draws_them(demo):
    """The recorder's default keys: the classifier's combined results and decision events, no
    per-primitive result (so the classifier published none); the .rrd's lanes come from the batches."""
    from mcap.reader import make_reader

    from shared.codec import decode_message
    from shared.messages import RecognitionBatch
    from tests.shared.test_recording_rerun import scalar_row_counts

    with open(demo["_out"] / "demo.mcap", "rb") as fh:
        reader = make_reader(fh)
        topics = {ch.topic for ch in reader.get_summary().channels.values()}
        batches = [decode_message(RecognitionBatch, m.data)
                   for _, _, m in reader.iter_messages(topics=["recognition/robot/ares"])]
    recognition = {t for t in topics if t.startswith("recognition/")}
    assert {"recognition/robot/ares", "recognition/robot/ares/jab/events"} <= recognition, recognition
    assert all(len(t.split("/")) == 3 or t.endswith("/events") for t in recognition), recognition
    frames = {p: 0 for p in PRIMITIVES}
    for b in batches:
        for p in b.primitives:
            frames[p] += len(b.seq)
    assert all(n >= demo["robot"]["frames_heard"] for n in frames.values()), (frames, demo["robot"])
    rows = scalar_row_counts(demo["_out"] / "demo.rrd")
    assert {p: rows.get(f"/recognition/robot/ares/{p}") for p in PRIMITIVES} == frames, rows


def test_every_frame_is_classified_for_every_primitive(demo):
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


def test_each_movement_is_recognized_as_itself(demo):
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


def test_rests_and_the_other_arms_strikes_are_rejected(demo):
    rest = demo["rest"]
    other = {(m["primitive"], p): m["recognized_fraction"][p] for m in demo["movements"] for p in PRIMITIVES
             if ARM[p] != ARM[m["primitive"]]}
    assert len(other) == 12  # left strikes x right primitives and back: 3 x 2 + 2 x 3
    assert max(rest["recognized_fraction"].values()) <= REST_MAX, rest
    assert max(other.values()) <= OTHER_ARM_MAX, other
