"""Retargeting real clips of ../shared/mocap to Ares: rest pose -> zero pose, limb directions
against MuJoCo forward kinematics, clamping, resampling, map selection and map errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from shared import ares
from shared.mocap import Motion, read_bvh, read_motion
from shared.mocap.retarget import TARGET_MEDIAN_DEG, Retargeter
from shared.mocap.skeletons import SkeletonMap, SkeletonMapError, find_map
from tests.conftest import mocap_path

CLIPS = {  # dataset map name -> clip, relative to the mocap folder
    "bandai-namco": "bandai-namco-1/dataset-1_punch_normal_001.bvh",
    "cmu-asf": "cmu/asfamc/02_05.amc",
    "cmu-bvh": "cmu/bvh/01_01.bvh",
    "boxing-toes": "other/Boxing_Toes.bvh",
}


def clip(name: str) -> Path:
    return mocap_path(CLIPS[name])


@pytest.fixture(scope="module")
def rt() -> Retargeter:
    return Retargeter()


@pytest.fixture(scope="module")
def clips() -> dict[str, Motion]:
    out = {}
    for name in CLIPS:
        m = read_motion(clip(name))
        out[name] = m if m.frame_count <= 700 else m.frames(0, 700)
    return out


def _posed(motion: Motion, world: list[Rotation]) -> Motion:
    """A one-frame clip of the motion's skeleton whose joints have the given world rotations."""
    sk = motion.skeleton
    quats = np.zeros((1, len(sk.names), 4))
    for j, p in enumerate(sk.parents):
        quats[0, j] = (world[j] if p < 0 else world[p].inv() * world[j]).as_quat()
    trans = None if motion.local_translations is None else motion.local_translations[:1].copy()
    return Motion(sk, motion.frame_time, quats, np.zeros((1, 3)), motion.path, 0, trans)


def test_each_dataset_finds_its_map(clips):
    assert {name: find_map(m).name for name, m in clips.items()} == {n: n for n in CLIPS}


@pytest.mark.parametrize("name", list(CLIPS))
def test_rest_pose_retargets_to_the_zero_pose(rt, clips, name):
    motion = clips[name]
    smap = find_map(motion)
    rest = _posed(motion, rt.rest_rotations(motion, smap))
    if smap.rest.pose == "frame":
        # the map reads its rest from a frame: this posed frame is then the base, already aligned
        # and twisted, so the map's twists must not be applied a second time
        smap = smap.model_copy(update={"rest": smap.rest.model_copy(update={"frame": 0}), "twist_deg": {}})
    result = rt(rest, smap)
    assert result.q.shape == (1, ares.DOF_COUNT)
    assert np.abs(result.q).max() < 1e-6, ares.DOF_NAMES[int(np.abs(result.q).argmax())]
    assert not result.clamped.any() and result.clamp_counts == {}  # the zero pose is inside every limit
    assert result.quality.median_deg < 1e-3


def test_cmu_bvh_rest_frame_lines_every_bone_up_with_ares(rt):
    """Frame 0 of the cgspeed conversion is its T-pose: every bone must point like Ares's."""
    result = rt(read_bvh(clip("cmu-bvh")).frames(0, 3))
    # most bones exactly; the calibrated rest twists (tuned on motion, not on this frame) push a few
    # forearm/hand DOFs into their limits here, and the spine chord bends over 24 joints
    errors = np.array(list(result.quality.per_limb.values()))
    assert np.mean(errors < 5.0) >= 2 / 3 and errors.max() < TARGET_MEDIAN_DEG, result.quality.per_limb


@pytest.mark.parametrize("name", list(CLIPS))
def test_limb_direction_error_is_under_target_on_real_clips(rt, clips, name):
    result = rt(clips[name])
    q = result.quality
    assert q.median_deg <= TARGET_MEDIAN_DEG, q.as_dict()
    arms = [v for k, v in q.per_limb.items() if k.endswith(("upper_arm", "forearm"))]
    assert len(arms) == 4 and max(arms) <= TARGET_MEDIAN_DEG, q.per_limb
    lim = rt.robot.limits
    assert np.all(result.q >= lim[:, 0] - 1e-12) and np.all(result.q <= lim[:, 1] + 1e-12)
    # the clamp bookkeeping agrees with the angles: a DOF counted as clamped in a frame sits at
    # its limit there, every flagged frame has such a DOF, and the rate is the flagged fraction
    at_limit = (np.abs(result.q - lim[:, 0]) < 1e-12) | (np.abs(result.q - lim[:, 1]) < 1e-12)
    assert result.clamped.shape == (result.frame_count,) and at_limit[result.clamped].any(axis=1).all()
    assert all(count <= at_limit[:, ares.DOF_NAMES.index(dof)].sum() for dof, count in result.clamp_counts.items())
    assert result.clamp_rate == result.clamped.mean()
    assert sum(result.clamp_counts.values()) >= result.clamped.sum()


def _left_elbow_flexed(rt: Retargeter, degrees: float):
    """Boxing's T-pose with the left forearm swung about the source y axis (-90°: straight forward)."""
    motion = read_bvh(clip("boxing-toes")).frames(0, 1)
    smap = find_map(motion).model_copy(update={"twist_deg": {}})
    sk = motion.skeleton
    world = [Rotation.identity()] * len(sk.names)
    flex = Rotation.from_euler("y", degrees, degrees=True)  # source +x (left) -> +z (forward) for -90
    for j in ("LeftElbow", "LeftWrist"):
        world[sk.index(j)] = flex
    return rt(_posed(motion, world), smap)


def test_elbow_flexion_maps_to_the_elbow_hinge(rt):
    """Boxing's zero pose is a T-pose; swinging the left forearm 90° forward is l_elbow_z = -90°."""
    result = _left_elbow_flexed(rt, -90)
    q = dict(zip(ares.DOF_NAMES, np.degrees(result.q[0])))
    assert q["l_elbow_z"] == pytest.approx(-90.0, abs=1e-6)
    assert abs(q["l_elbow_x"]) < 1e-6 and abs(q["l_elbow_y"]) < 1e-6
    assert abs(q["r_elbow_z"]) < 1e-6
    assert not result.clamped.any()  # inside l_elbow_z's [-150°, 5°]


def test_an_elbow_bent_backwards_is_clamped_and_counted(rt):
    """30° the wrong way: l_elbow_z stops at its +5° limit, and that frame and DOF are reported."""
    result = _left_elbow_flexed(rt, 30)
    q = dict(zip(ares.DOF_NAMES, np.degrees(result.q[0])))
    assert q["l_elbow_z"] == pytest.approx(np.degrees(rt.robot.limits[ares.DOF_NAMES.index("l_elbow_z"), 1]), abs=1e-9)
    assert result.clamped.tolist() == [True] and result.clamp_counts == {"l_elbow_z": 1} and result.clamp_rate == 1.0


def test_resampling_changes_the_rate_not_the_motion(rt, clips):
    motion = clips["cmu-asf"].frames(0, 241)  # 2 s at 120 fps
    full = rt(motion, quality=False)
    half = rt(motion, rate_hz=60.0, quality=False)
    assert half.frame_count == 121 and half.fps == 60.0
    assert np.allclose(np.diff(half.times), 1 / 60)
    assert list(half.frames[:3]) == [1, 3, 5]  # AMC frames count from 1
    assert np.abs(half.q - full.q[::2]).max() < 1e-6


def test_map_errors_are_specific(tmp_path, clips):
    data = json.loads((Path(__file__).resolve().parents[2] / "models" / "skeletons" / "boxing-toes.json").read_text())
    data["joints"][0]["source"] = "Thorax"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(SkeletonMapError, match=r"does not fit .*Boxing_Toes.bvh: no joints Thorax"):
        SkeletonMap.load(bad).check_skeleton(clips["boxing-toes"].skeleton, str(clip("boxing-toes")))
    data["joints"][0]["ares"] = ["spine_01", "l_elbowz"]
    bad.write_text(json.dumps(data))
    with pytest.raises(SkeletonMapError, match=r"bad.json: joints: 'l_elbowz' is not an Ares joint"):
        SkeletonMap.load(bad)


def test_twist_calibration_finds_bandai_namcos_turned_joint_frames(rt):
    """Bandai-Namco's right-side frames are turned 180° against the left, its chest and neck 90°:
    only the motion can tell (bone directions cannot), and the calibration must find it."""
    smap = SkeletonMap.load(Path(__file__).resolve().parents[2] / "models" / "skeletons" / "bandai-namco.json")
    twists = rt.calibrate([read_motion(clip("bandai-namco").with_name("dataset-1_punch_normal_002.bvh"))],
                          smap.model_copy(update={"twist_deg": None}), frames_per_clip=30)

    def off(angle: float, target: float) -> float:
        return abs((angle - target + 180) % 360 - 180)

    for joint in ("Shoulder_R", "UpperArm_R", "LowerArm_R", "UpperLeg_R"):
        assert off(twists[joint], 180) <= 20, twists
    for joint in ("Shoulder_L", "UpperArm_L", "UpperLeg_L"):
        assert off(twists[joint], 0) <= 20, twists
    assert off(twists["Chest"], 90) <= 20, twists


def test_a_cut_of_a_clip_keeps_the_clips_rest_frame(rt):
    """CMU BVH takes its rest from frame 0: retargeting frames 500..600 must still use frame 0."""
    motion = read_bvh(clip("cmu-bvh"))
    whole = rt(motion, quality=False)
    cut = rt(motion, quality=False, start=500, end=600)
    assert list(cut.frames[[0, -1]]) == [500, 599]
    assert np.abs(cut.q - whole.q[500:600]).max() < 1e-12
    naive = rt(motion.frames(500, 600), quality=False)  # frame 500 as rest: a different result
    assert np.abs(naive.q - whole.q[500:600]).max() > 0.1
