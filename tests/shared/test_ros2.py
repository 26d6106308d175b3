"""sensor_msgs/msg/JointState in CDR: our fast encoder writes exactly what rosbags' serializer writes,
and the MCAP project's ROS 2 decoder (mcap-ros2-support) reads it back."""

from __future__ import annotations

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic
from rosbags.typesys import Stores, get_typestore

from shared import ares, ros2

STORE = get_typestore(Stores.ROS2_JAZZY)
RNG = np.random.default_rng(14)


def reference(stamp: float, names, positions, velocities, effort, frame_id: str) -> bytes:
    t = STORE.types
    sec, nanosec = ros2.stamp_parts(stamp)
    msg = t[ros2.JOINT_STATE](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id),
        name=list(names), position=np.asarray(positions, dtype=float),
        velocity=np.zeros(0) if velocities is None else velocities, effort=np.zeros(0) if effort is None else effort)
    return bytes(STORE.serialize_cdr(msg, ros2.JOINT_STATE))


@pytest.mark.parametrize("names, with_velocity, with_effort, frame_id, stamp", [
    (ares.DOF_NAMES, True, False, "", 12.34),          # the simulator's frames
    (ares.DOF_NAMES, False, False, "", 0.0),
    (("ab", "c"), False, False, "", 1.000000005),       # names of every length mod 4 (padding)
    (("x",), True, True, "base_link", 86400.25),         # effort and a frame id
    ((), False, False, "odd", -3.25),                   # no joints, negative time
])
def test_bytes_are_the_reference_serializers_and_decode_back(names, with_velocity, with_effort, frame_id, stamp):
    pos = RNG.normal(size=len(names))
    vel = RNG.normal(size=len(names)) if with_velocity else None
    eff = RNG.normal(size=len(names)) if with_effort else None
    cdr = ros2.JointStateCdr(frame_id)
    data = cdr.encode(stamp, names, pos, vel, eff)
    assert data == reference(stamp, names, pos, vel, eff, frame_id)
    assert cdr.encode(stamp, names, pos, vel, eff) == data  # the cached name block gives the same bytes
    msg = generate_dynamic(ros2.JOINT_STATE, ros2.definition().decode())[ros2.JOINT_STATE](data)
    assert msg.name == list(names) and list(msg.position) == pos.tolist() and msg.header.frame_id == frame_id
    assert list(msg.velocity) == ([] if vel is None else vel.tolist())
    assert msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 == pytest.approx(stamp, abs=1e-9)


def test_definition_is_rosbag2s_and_stamps_split_exactly():
    text = ros2.definition().decode()
    assert text.splitlines()[:5] == ["std_msgs/Header header", "string[] name", "float64[] position",
                                     "float64[] velocity", "float64[] effort"]
    assert "MSG: builtin_interfaces/Time" in text
    assert ros2.stamp_parts(1.5) == (1, 500_000_000)
    assert ros2.stamp_parts(-0.25) == (-1, 750_000_000)  # nanosec stays in [0, 1e9)
    assert ros2.stamp_parts(2.9999999999) == (3, 0)
    with pytest.raises(ValueError, match="finite"):
        ros2.stamp_parts(float("nan"))
