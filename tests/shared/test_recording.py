"""MCAP side of the recorder: key -> type mapping, decoding, chunked/rotating writing, recovery."""

from __future__ import annotations

import base64
import io
import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from mcap_ros2._dynamic import generate_dynamic

from shared import ares, ros2
from shared.codec import JointCommand, JointState, decode_message, encode_joint_command, encode_joint_state, encode_message
from shared.messages import (
    MESSAGE_TYPES,
    ControllerEvent,
    ErrorReport,
    JointStateRecord,
    RecognitionBatch,
    RecognitionResult,
)
from shared.recording.mcap_sink import McapSink
from shared.recording.records import RECORD_TYPES, JointStateOrigin, RawRecord, schema_bytes
from shared.recording.recover import RecoverError, recover
from shared.recording.topics import JOINT_COMMAND, JOINT_STATE, Decoder, joint_block, kind_of

RERUN = Path(sys.executable).parent / "rerun"
RNG = np.random.default_rng(81)


def joint_frame(i: int, inline: bool = False, names=ares.DOF_NAMES) -> bytes:
    pos = RNG.uniform(-2, 2, len(names))
    return encode_joint_state(JointState(tuple(names), pos, stamp=0.01 * i, seq=i, stream="ares"), names_inline=inline)


def read_all(path: Path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        out = [(s, c, m) for s, c, m in reader.iter_messages()]
        meta = list(reader.iter_metadata())
        summary = reader.get_summary()
    return out, meta, summary


@pytest.mark.parametrize("key, kind", [
    ("robot/ares/joint_states", JOINT_STATE),
    ("mocap/cmu_02_05/joint_states", JOINT_STATE),
    ("robot/ares/joint_commands", JOINT_COMMAND),
    ("robot/ares/events", "ControllerEvent"),
    ("recognition/robot/ares/jab", "RecognitionResult"),
    ("recognition/robot/ares", "RecognitionBatch"),
    ("recognition/mocap/x/hook/events", "DecisionEvent"),
    ("prediction/robot/ares/jab", "Prediction"),
    ("service/simulator/h-1/stats", "ServiceStats"),
    ("service/simulator/h-1/errors", "ErrorReport"),
    ("robot/ares/errors", "ErrorReport"),
    ("something/else", None),
    ("robot/ares/perform", None),
])
def test_kind_of_key(key, kind):
    assert kind_of(key) == kind


def ros2_decode(data: bytes):
    """A sensor_msgs/msg/JointState as mcap-ros2-support (the MCAP project's ROS 2 reader) decodes it."""
    return generate_dynamic(ros2.JOINT_STATE, ros2.definition().decode())[ros2.JOINT_STATE](data)


def test_joint_states_are_ros2_joint_state_messages_with_their_origin_beside_them():
    dec = Decoder()
    vel = RNG.normal(size=132)
    js = JointState(ares.DOF_NAMES, RNG.uniform(-3, 3, 132), velocities=vel, stamp=12.5, seq=41,
                    stream="human", source="cmu/02_05.amc", frame=7)
    rec = dec.decode("mocap/human/joint_states", encode_joint_state(js, names_inline=False), recv_ns=5)
    assert rec.error is None and rec.schema == "sensor_msgs/msg/JointState" and rec.topic == "mocap/human/joint_states"
    msg = ros2_decode(rec.data)
    assert msg.name == list(ares.DOF_NAMES) and msg.header.frame_id == ""
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 500_000_000)
    assert list(msg.position) == js.positions.tolist() and list(msg.velocity) == vel.tolist()  # exact floats
    assert list(msg.effort) == []  # not measured: empty, as the message allows
    assert rec.publish_ns == 12_500_000_000 and rec.sequence == 41
    (origin,) = rec.extra  # the mocap file and frame, which JointState has no field for
    assert origin.topic == "mocap/human/joint_states/origin" and origin.schema == "JointStateOrigin"
    assert decode_message(JointStateOrigin, origin.data) == JointStateOrigin(seq=41, stamp=12.5, source="cmu/02_05.amc",
                                                                             frame=7)
    robot = JointState(ares.DOF_NAMES, np.zeros(132), stamp=0.01, seq=1, stream="ares")  # no source, no velocities
    rec = dec.decode("robot/ares/joint_states", encode_joint_state(robot), recv_ns=5)
    assert rec.extra == () and list(ros2_decode(rec.data).velocity) == []


def test_joint_commands_are_the_models_json():
    dec = Decoder()
    cmd = JointCommand(("r_elbow_x", "r_elbow_y"), np.array([0.1, -0.2]), kp=np.array([50.0, 60.0]), stamp=1.0, seq=3,
                       stream="äres \"2\"", source="ü/ß.bvh")
    rec = dec.decode("robot/ares/joint_commands", encode_joint_command(cmd), recv_ns=5)
    model = JointStateRecord(kind="command", stream="äres \"2\"", seq=3, stamp=1.0, names=["r_elbow_x", "r_elbow_y"],
                             positions=[0.1, -0.2], kp=[50.0, 60.0], source="ü/ß.bvh")
    assert rec.schema == "JointStateRecord" and rec.data == model.model_dump_json().encode()
    jsonschema.validate(json.loads(rec.data), json.loads(schema_bytes("JointStateRecord")))
    back = decode_message(JointStateRecord, rec.data)
    assert back.kind == "command" and back.kp == [50.0, 60.0] and back.velocities is None
    tiny = JointCommand(("a_x", "b_x"), np.array([5e-324, 1e300]), stamp=2.0**33)
    assert dec._joint("k", tiny, "command", 0).data == JointStateRecord(
        kind="command", stamp=2.0**33, seq=0, names=["a_x", "b_x"], positions=[5e-324, 1e300]).model_dump_json().encode()


def test_json_messages_are_validated_and_timed_by_their_own_clock():
    dec = Decoder()
    ev = ControllerEvent(kind="started", id="j1", primitive="jab", sim_time=3.25, duration_s=0.8)
    rec = dec.decode("robot/ares/events", encode_message(ev), recv_ns=99)
    assert rec.schema == "ControllerEvent" and rec.publish_ns == 3_250_000_000 and rec.value == ev
    err = ErrorReport(service="sim", code="decode", detail="x", wall_time=1.7e9)
    rec = dec.decode("service/sim/a/errors", encode_message(err), recv_ns=99)
    assert rec.schema == "ErrorReport" and rec.publish_ns == 1_700_000_000_000_000_000
    # messages without a seq field get a per-key counter
    assert [dec.decode("robot/ares/events", encode_message(ev), 1).sequence for _ in range(2)] == [1, 2]


@pytest.mark.parametrize("key, payload, error", [
    ("robot/ares/joint_states", b"\x00\x01garbage", "decode"),
    ("robot/ares/joint_states", joint_frame(0, names=("a_x", "b_x")), "unknown_layout"),
    ("robot/ares/events", b"{not json", "decode"),
    ("robot/ares/events", json.dumps({"kind": "exploded", "sim_time": 1.0}).encode(), "decode"),
    ("recognition/robot/ares/jab", json.dumps({"probability": 2.0}).encode(), "decode"),
    ("no/such/key", b"hello", "unknown_key"),
])
def test_undecodable_payloads_become_raw_records(key, payload, error):
    rec = Decoder().decode(key, payload, recv_ns=123)
    assert rec.error == error and rec.topic == "_raw/" + key and rec.schema == "RawRecord"
    raw = decode_message(RawRecord, rec.data)
    assert base64.b64decode(raw.payload_base64) == payload and raw.size == len(payload) and raw.key == key
    assert rec.publish_ns == 123


def test_nonfinite_joint_frame_is_raw():
    pos = np.zeros(132)
    pos[5] = math.nan
    payload = encode_joint_state(JointState(ares.DOF_NAMES, pos, stamp=1.0), names_inline=False)
    rec = Decoder().decode("robot/ares/joint_states", payload, 1)
    assert rec.error == "nonfinite" and "spine_02_z" in rec.detail


def test_every_record_type_has_a_valid_json_schema():
    for name in RECORD_TYPES:
        jsonschema.Draft202012Validator.check_schema(json.loads(schema_bytes(name)))
    assert set(MESSAGE_TYPES) <= set(RECORD_TYPES)


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def write_mixed(sink: McapSink, n: int, dec: Decoder | None = None) -> dict[str, int]:
    dec = dec or Decoder()
    counts: dict[str, int] = {}
    for i in range(n):
        payloads = [("robot/ares/joint_states", joint_frame(i))]
        if i % 4 == 0:
            res = RecognitionResult(source="robot", stream="ares", primitive="jab", seq=i, stamp=0.01 * i,
                                    probability=0.25, log_likelihood_ratio=-1.1, decision=False, phase=0.1, n=2, frames=i)
            payloads.append(("recognition/robot/ares/jab", encode_message(res)))
        if i % 10 == 0:
            payloads.append(("robot/ares/events", b"oops"))
        for key, payload in payloads:
            rec = dec.decode(key, payload, recv_ns=1_000 + i)
            sink.write(rec.topic, rec.schema, rec.data, log_ns=1_000 + i, publish_ns=rec.publish_ns, sequence=rec.sequence)
            counts[rec.topic] = counts.get(rec.topic, 0) + 1
    return counts


def test_mcap_reads_back_with_counts_schemas_and_metadata(tmp_path):
    sink = McapSink(tmp_path / "a.mcap", chunk_bytes=64 * 1024, metadata={"config": "{}", "versions": "{}"})
    counts = write_mixed(sink, 200)
    sink.close()
    messages, meta, summary = read_all(tmp_path / "a.mcap")
    got: dict[str, int] = {}
    for schema, channel, message in messages:
        got[channel.topic] = got.get(channel.topic, 0) + 1
        if schema.name == ros2.JOINT_STATE:
            assert (schema.encoding, channel.message_encoding) == ("ros2msg", "cdr") and schema.data == ros2.definition()
            assert len(ros2_decode(message.data).position) == 132
        else:
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            decode_message(RECORD_TYPES[schema.name], message.data)
    assert got == counts == {"robot/ares/joint_states": 200, "recognition/robot/ares/jab": 50, "_raw/robot/ares/events": 20}
    assert summary.statistics.message_count == 270
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    # bounded in size: each chunk is closed by the first message that takes it to 64 KiB (~3.3 kB
    # CDR frames: 10 chunks here), the last one by close()
    *full_chunks, last = summary.chunk_indexes
    assert len(full_chunks) >= 8 and all(64 * 1024 <= ci.uncompressed_size < 64 * 1024 + 8 * 1024 for ci in full_chunks)
    assert last.uncompressed_size < 64 * 1024 + 8 * 1024
    assert meta[0].name == "ares.recorder" and meta[0].metadata["part"] == "0" and "config" in meta[0].metadata
    proc = subprocess.run([str(RERUN), "mcap", "check", str(tmp_path / "a.mcap")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_chunks_are_closed_on_time(tmp_path):
    clock = FakeClock()
    sink = McapSink(tmp_path / "t.mcap", chunk_bytes=1 << 30, chunk_seconds=0.5, clock=clock)
    write_mixed(sink, 3)
    before = sink.bytes_written
    clock.t = 0.4
    sink.tick()
    assert sink.bytes_written == before  # still in the open chunk
    clock.t = 0.6
    sink.tick()
    assert sink.bytes_written > before and sink.stats.chunks == 1  # on disk without any new message
    sink.close()


def test_rotation_by_size_and_by_duration(tmp_path):
    sink = McapSink(tmp_path / "r.mcap", chunk_bytes=16 * 1024, rotate_bytes=40 * 1024)
    counts = write_mixed(sink, 120)
    sink.close()
    assert len(sink.stats.files) >= 3
    assert sink.stats.files[1] == tmp_path / "r-001.mcap"
    total = sum(len(read_all(p)[0]) for p in sink.stats.files)
    assert total == sum(counts.values())
    assert [read_all(p)[1][0].metadata["part"] for p in sink.stats.files] == [str(i) for i in range(len(sink.stats.files))]

    clock = FakeClock()
    sink = McapSink(tmp_path / "d.mcap", rotate_seconds=10.0, clock=clock)
    write_mixed(sink, 5)
    clock.t = 10.5
    sink.tick()
    write_mixed(sink, 5)
    clock.t = 30.0
    sink.tick()  # rotates once more; the new, empty part stays a valid file
    sink.close()
    assert [len(read_all(p)[0]) for p in sink.stats.files] == [8, 8, 0]  # 5 frames, 2 results, 1 raw each


def test_recover_truncated_file_keeps_every_complete_chunk(tmp_path):
    sink = McapSink(tmp_path / "full.mcap", chunk_bytes=32 * 1024)
    write_mixed(sink, 300)
    sink.close()
    full, _, summary = read_all(tmp_path / "full.mcap")
    data = (tmp_path / "full.mcap").read_bytes()
    # where each chunk record ends in the file, and how many messages it holds
    chunk_ends = [(ci.chunk_start_offset + ci.chunk_length, messages_in_chunk(data, ci)) for ci in summary.chunk_indexes]
    assert len(chunk_ends) > 10 and sum(n for _, n in chunk_ends) == len(full)
    for cut in (0.3, 0.61, 0.9, 0.999):
        size = int(len(data) * cut)
        broken = tmp_path / f"cut{cut}.mcap"
        broken.write_bytes(data[:size])
        out = tmp_path / f"cut{cut}.recovered.mcap"
        report = recover(broken, out)
        assert report.truncated and not report.complete
        got, meta, _ = read_all(out)
        # a prefix of the original, in order: exactly the messages of the chunks that end before
        # the cut, so only the chunk that was cut is lost
        assert [m.data for _, _, m in got] == [m.data for _, _, m in full[: len(got)]]
        assert report.messages == len(got) == sum(n for end, n in chunk_ends if end <= size)
        assert meta and meta[0].name == "ares.recorder"
        proc = subprocess.run([str(RERUN), "mcap", "check", str(out)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    report = recover(tmp_path / "full.mcap", tmp_path / "again.mcap")
    assert report.complete and not report.truncated and report.messages == len(full)


def messages_in_chunk(data: bytes, index) -> int:
    """Messages in the chunk record a ChunkIndex points at (opcode, u64 length, then the record)."""
    (length,) = struct.unpack_from("<Q", data, index.chunk_start_offset + 1)
    body = data[index.chunk_start_offset + 9:index.chunk_start_offset + 9 + length]
    return sum(isinstance(r, Message) for r in breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(body)))))


def test_recover_rejects_non_mcap(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world")
    with pytest.raises(RecoverError, match="not an MCAP file"):
        recover(bad, tmp_path / "y.mcap")


@pytest.mark.parametrize("argv, message", [
    (["--mcap", ""], "nothing to record into"),
    (["--chunk-seconds", "0"], "chunk_seconds must be > 0"),
    (["--keys"], "at least one key expression"),
    (["--keys", "robot//x"], "not a Zenoh key expression"),
    (["--compression", "lz5"], "invalid choice"),
    (["--rerun-port", "70000", "--rerun-serve"], "rerun_port must be a TCP port"),
])
def test_recorder_config_errors_are_clear(argv, message, capsys):
    from services.recorder.main import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_recover_command_reports_counts(tmp_path, capsys):
    from services.recover.main import main

    sink = McapSink(tmp_path / "k.mcap", chunk_bytes=16 * 1024)
    write_mixed(sink, 50)
    sink.close()
    data = (tmp_path / "k.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    assert main([str(tmp_path / "cut.mcap")]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    summary = read_all(tmp_path / "k.mcap")[2]
    kept = sum(messages_in_chunk(data, ci) for ci in summary.chunk_indexes
               if ci.chunk_start_offset + ci.chunk_length <= len(data) // 2)
    assert report["truncated"] and report["messages"] == kept > 0  # the chunks before the cut (33 of 68 messages)
    assert len(read_all(tmp_path / "cut.recovered.mcap")[0]) == report["messages"]
    (tmp_path / "not.mcap").write_bytes(b"nope")
    assert main([str(tmp_path / "not.mcap")]) == 2


def stream_frames(n: int, streams=("ares", "bbbb", "cccc"), velocities: bool = False) -> tuple[list[str], list[bytes]]:
    """n frames round robin over streams (keys robot/<stream>/joint_states), each stream's seq 0, 1, …"""
    keys_, payloads = [], []
    for i in range(n):
        stream = streams[i % len(streams)]
        pos = RNG.uniform(-2, 2, ares.DOF_COUNT)
        vel = RNG.uniform(-5, 5, ares.DOF_COUNT) if velocities else None
        keys_.append(f"robot/{stream}/joint_states")
        payloads.append(encode_joint_state(JointState(ares.DOF_NAMES, pos, vel, stamp=0.001 * i + 0.3,
                                                      seq=i // len(streams), stream=stream), names_inline=False))
    return keys_, payloads


@pytest.mark.parametrize("velocities", [False, True])
def test_a_block_of_joint_frames_is_what_frame_by_frame_decoding_gives(velocities):
    keys_, payloads = stream_frames(30, velocities=velocities)
    block = joint_block(Decoder(), keys_, payloads)
    assert block is not None and len(block) == 30
    one = Decoder()
    for i, (key, payload) in enumerate(zip(keys_, payloads)):
        rec = one.decode(key, payload, recv_ns=0)
        assert block.keys[i] == rec.topic and block.schema == rec.schema
        assert block.rows[i].tobytes() == rec.data
        assert (int(block.publish_ns[i]), int(block.sequences[i])) == (rec.publish_ns, rec.sequence)
        state = block.state(i)
        assert (state.stream, state.seq, state.stamp) == (rec.value.stream, rec.value.seq, rec.value.stamp)
        assert np.array_equal(state.positions, rec.value.positions)


def test_frames_the_block_path_must_not_take_go_frame_by_frame():
    keys_, payloads = stream_frames(12)
    nan = bytearray(payloads[5])
    nan[-8:] = struct.pack("<d", math.nan)
    for bad in ([*payloads[:5], bytes(nan), *payloads[6:]],  # one NaN position
                [p[:40] + bytes([p[40]]) for p in payloads],  # truncated after the header
                [*payloads[:3], payloads[3][:-8], *payloads[4:]],  # one short frame
                [*payloads[:2], payloads[2][:8] + struct.pack("<q", -1) + payloads[2][16:], *payloads[3:]]):  # bad seq
        assert joint_block(Decoder(), keys_, bad) is None
    # frames announcing their names inline (the codec registers them: frame by frame)
    inline = [encode_joint_state(JointState(ares.DOF_NAMES, np.zeros(ares.DOF_COUNT), stamp=0.1 * i, seq=i, stream="ares"))
              for i in range(6)]
    assert joint_block(Decoder(), ["robot/ares/joint_states"] * 6, inline) is None
    # a frame whose stream label differs from the key's first frame's
    relabeled = list(payloads)
    relabeled[3] = encode_joint_state(JointState(ares.DOF_NAMES, np.zeros(ares.DOF_COUNT), stamp=1.0, seq=1, stream="zzzz"),
                                      names_inline=False)
    assert joint_block(Decoder(), keys_, relabeled) is None


def test_blocks_and_single_messages_read_back_in_the_official_reader(tmp_path):
    sink = McapSink(tmp_path / "b.mcap", chunk_bytes=16 * 1024)
    dec = Decoder()
    keys_, payloads = stream_frames(90)
    expected = {}
    for start in range(0, 90, 30):
        block = joint_block(dec, keys_[start:start + 30], payloads[start:start + 30])
        log_ns = np.arange(start, start + 30, dtype=np.int64) + 10**18
        sink.write_rows(block.keys, block.schema, block.rows, log_ns=log_ns, publish_ns=block.publish_ns,
                        sequences=block.sequences, metadata={k: {"zenoh_encoding": "x"} for k in block.keys})
        for i in range(30):
            expected[(block.keys[i], int(block.sequences[i]))] = (block.rows[i].tobytes(), int(log_ns[i]))
        res = RecognitionResult(source="robot", stream="ares", primitive="jab", seq=start, stamp=0.5, probability=0.5,
                                log_likelihood_ratio=0.0, decision=False, phase=0.2, n=2, frames=start + 1)
        rec = dec.decode("recognition/robot/ares/jab", encode_message(res), recv_ns=0)
        sink.write(rec.topic, rec.schema, rec.data, log_ns=10**18 + start, publish_ns=rec.publish_ns, sequence=start)
    sink.close()
    messages, _, summary = read_all(tmp_path / "b.mcap")
    joints = {(c.topic, m.sequence): (m.data, m.log_time) for s, c, m in messages if s.name == ros2.JOINT_STATE}
    assert joints == expected
    assert all(len(ros2_decode(data).position) == 132 for data, _ in joints.values())
    assert summary.statistics.message_count == 93 and summary.statistics.chunk_count > 3
    assert {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()} == {
        "robot/ares/joint_states": 30, "robot/bbbb/joint_states": 30, "robot/cccc/joint_states": 30,
        "recognition/robot/ares/jab": 3}
    assert all(c.metadata == {"zenoh_encoding": "x"} for c in summary.channels.values() if "joint" in c.topic)
    with open(tmp_path / "b.mcap", "rb") as fh:  # the message indexes too: a time-ranged read uses them
        ranged = list(make_reader(fh).iter_messages(starting_at=10**18 + 30, ending_before=10**18 + 60))
    assert len(ranged) == 31
    if RERUN.exists():
        check = subprocess.run([str(RERUN), "mcap", "check", str(tmp_path / "b.mcap")], capture_output=True, text=True)
        assert check.returncode == 0, check.stdout + check.stderr


def test_a_recognition_batch_is_recorded_timed_by_its_last_frame_and_numbered_by_its_counter():
    batch = RecognitionBatch(source="robot", stream="ares", instance="c1", model="paper", primitives=["jab", "hook"],
                             counter=7, seq=[4, 5], stamp=[0.04, 0.05], frames=[5, 6],
                             probability=[[0.1, 0.2], [0.3, 0.4]], log_likelihood_ratio=[[-1.0, -0.5], [0.0, 0.5]],
                             decision=[[False, False], [False, False]], phase=[[0.1, 0.2], [0.2, 0.3]])
    payload = encode_message(batch)
    rec = Decoder().decode("recognition/robot/ares", payload, recv_ns=1)
    assert rec.error is None and rec.schema == "RecognitionBatch" and rec.data == payload
    assert (rec.publish_ns, rec.sequence) == (50_000_000, 7)
    jsonschema.validate(json.loads(rec.data), json.loads(schema_bytes("RecognitionBatch")))


def test_blocks_split_at_chunk_bounds_and_rotate_like_single_writes(tmp_path):
    sink = McapSink(tmp_path / "r.mcap", chunk_bytes=8 * 1024, rotate_bytes=20 * 1024)
    dec = Decoder()
    keys_, payloads = stream_frames(120)
    for start in range(0, 120, 40):
        block = joint_block(dec, keys_[start:start + 40], payloads[start:start + 40])
        sink.write_rows(block.keys, block.schema, block.rows, log_ns=block.publish_ns, publish_ns=block.publish_ns,
                        sequences=block.sequences)
    sink.close()
    width = block.rows.shape[1] + 31
    files = sink.stats.files
    assert len(files) > 3 and sink.stats.messages == 120
    seen = []
    for path in files:
        messages, _, summary = read_all(path)
        assert summary.statistics.message_count == len(messages)
        assert all(len(ros2_decode(m.data).position) == 132 for _, _, m in messages)
        # a chunk closes at the first message that takes it to chunk_bytes (plus its schema and channels)
        assert all(ci.uncompressed_size < 8 * 1024 + width + 2048 for ci in summary.chunk_indexes)
        seen += [(c.topic, m.sequence) for _, c, m in messages]
    assert sorted(seen) == sorted((k, i // 3) for i, k in enumerate(keys_))
