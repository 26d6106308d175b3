"""Joint streams in MCAP: written the recorder's way, read back with the official reader."""

from __future__ import annotations

import numpy as np
import pytest

from shared import ares
from shared.recording.joint_streams import RecordingError, read_joint_states, write_joint_states


def test_round_trip_keeps_every_frame_bit_for_bit(tmp_path):
    rng = np.random.default_rng(4)
    times = np.arange(50) * 0.01 + 3.0
    q = rng.uniform(-1, 1, (50, ares.DOF_COUNT))
    path = write_joint_states(tmp_path / "run.mcap", times, q)
    got_t, got_q, seqs = read_joint_states(path)
    np.testing.assert_allclose(got_t, times, rtol=0, atol=1e-9)  # header.stamp: ROS time, to the nanosecond
    np.testing.assert_array_equal(got_q, q)
    np.testing.assert_array_equal(seqs, np.arange(50))


def test_recordings_made_before_joint_states_were_ros2_messages_still_read(tmp_path):
    from shared.messages import JointStateRecord
    from shared.recording.mcap_sink import McapSink

    q = np.random.default_rng(5).uniform(-1, 1, (4, ares.DOF_COUNT))
    sink = McapSink(tmp_path / "old.mcap")
    for k, row in enumerate(q):
        record = JointStateRecord(stream="ares", seq=10 + k, stamp=0.5 * k, names=list(ares.DOF_NAMES),
                                  positions=row.tolist())
        sink.write("robot/ares/joint_states", "JointStateRecord", record.model_dump_json().encode(), log_ns=k,
                   publish_ns=k)
    sink.close()
    times, got, seqs = read_joint_states(tmp_path / "old.mcap")
    np.testing.assert_array_equal(times, 0.5 * np.arange(4))
    np.testing.assert_array_equal(got, q)
    np.testing.assert_array_equal(seqs, 10 + np.arange(4))


def test_unreadable_recordings_are_clear_errors(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        read_joint_states(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="not a readable MCAP"):
        read_joint_states(junk)
    path = write_joint_states(tmp_path / "run.mcap", np.arange(3) * 0.01, np.zeros((3, ares.DOF_COUNT)))
    with pytest.raises(RecordingError, match="no joint states on 'mocap/x/joint_states'.*robot/ares/joint_states"):
        read_joint_states(path, "mocap/x/joint_states")
    with pytest.raises(ValueError, match="need times"):
        write_joint_states(tmp_path / "bad.mcap", [0.0], np.zeros((1, 12)))
