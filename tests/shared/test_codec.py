import numpy as np
import pytest

from shared import ares
from shared.codec import (
    CodecError, JointCommand, JointState, LayoutAnnouncer, LayoutRegistry, NonFiniteError, UnknownLayoutError,
    decode_joint_command, decode_joint_state, decode_message, encode_joint_command, encode_joint_state,
    encode_message, layout_id,
)
from shared.messages import PerformRequest, RecognitionResult


def state(**kw) -> JointState:
    rng = np.random.default_rng(0)
    base = dict(names=ares.DOF_NAMES, positions=rng.uniform(-1, 1, 132), velocities=rng.normal(size=132),
                stamp=12.5, seq=7, stream="ares", source="file.bvh", frame=42)
    base.update(kw)
    return JointState(**base)


def test_joint_state_round_trip_with_and_without_names():
    js = state()
    for inline in (True, False):
        out = decode_joint_state(encode_joint_state(js, names_inline=inline))
        assert out.names == js.names and out.seq == 7 and out.stamp == 12.5
        assert (out.stream, out.source, out.frame) == ("ares", "file.bvh", 42)
        np.testing.assert_array_equal(out.positions, js.positions)
        np.testing.assert_array_equal(out.velocities, js.velocities)


def test_compact_encoding():
    payload = encode_joint_state(state(velocities=None, source=""), names_inline=False)
    assert len(payload) < 132 * 8 + 64


def test_unknown_layout_until_names_arrive():
    registry = LayoutRegistry()
    names = ("a_x", "a_y")
    js = JointState(names, np.array([0.1, 0.2]))
    with pytest.raises(UnknownLayoutError):
        decode_joint_state(encode_joint_state(js, names_inline=False), registry)
    decode_joint_state(encode_joint_state(js, names_inline=True), registry)
    assert decode_joint_state(encode_joint_state(js, names_inline=False), registry).names == names


def test_command_round_trip_and_kind_check():
    cmd = JointCommand(("r_elbow_y",), np.array([-1.0]), kp=np.array([200.0]), stamp=1.0, seq=3)
    payload = encode_joint_command(cmd)
    out = decode_joint_command(payload)
    assert out.names == ("r_elbow_y",) and out.kp.tolist() == [200.0]
    with pytest.raises(CodecError, match="joint command, not a joint state"):
        decode_joint_state(payload)


@pytest.mark.parametrize(
    "payload, message",
    [
        (b"", "shorter than"),
        (b"XX" + bytes(60), "not a joint frame"),
        (encode_joint_state(state())[:-3], "should be"),
        (encode_joint_state(state()) + b"\0", "should be"),
    ],
)
def test_garbage_is_rejected_clearly(payload, message):
    with pytest.raises(CodecError, match=message):
        decode_joint_state(payload)


def test_non_finite_positions_are_rejected_by_name():
    pos = np.zeros(132)
    pos[5] = np.nan
    payload = encode_joint_state(state(positions=pos))
    with pytest.raises(NonFiniteError, match=ares.DOF_NAMES[5]):
        decode_joint_state(payload)
    assert np.isnan(decode_joint_state(payload, allow_nonfinite=True).positions[5])


def test_shape_mismatch_on_encode():
    with pytest.raises(CodecError, match="132 joint names"):
        encode_joint_state(state(positions=np.zeros(3)))


def test_layout_announcer_and_ids():
    announce = LayoutAnnouncer(every=3)
    assert [announce(1) for _ in range(7)] == [True, False, False, True, False, False, True]
    assert layout_id(ares.DOF_NAMES) == ares.LAYOUT_ID != layout_id(ares.DOF_NAMES[::-1])


def test_json_messages_round_trip_and_name_bad_fields():
    req = PerformRequest(primitive="jab", target=[0.5, 0.1, 1.4], duration_s=0.5)
    assert decode_message(PerformRequest, encode_message(req)) == req
    with pytest.raises(CodecError, match="target"):
        decode_message(PerformRequest, b'{"primitive": "jab", "target": [1, 2]}')
    with pytest.raises(CodecError, match="not both"):
        decode_message(PerformRequest, b'{"primitive": "jab", "target": [1, 2, 3], "params": [1, 2, 3]}')
    with pytest.raises(CodecError, match="invalid RecognitionResult"):
        decode_message(RecognitionResult, b"not json")
