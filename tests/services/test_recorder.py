"""``ares record`` as a real process on a real Zenoh router, fed by real publishers (multi-process).

Checks: per-channel counts and decodable messages after SIGTERM (nothing lost), `rerun mcap check`
on the file, bad payloads kept on raw channels while the recorder keeps running, and SIGKILL
followed by ``ares recover`` losing at most one chunk.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from shared import ares, keys
from shared.bus import client_config, open_session
from shared.codec import JOINT_FRAME_ENCODING, JointState, decode_message, encode_joint_state, encode_message, json_encoding
from shared.messages import ControllerEvent, DecisionEvent, ErrorReport, Prediction, RecognitionBatch, ServiceStats
from shared.recording.records import RECORD_TYPES, schema_bytes
from tests.conftest import wait_for
from tests.shared.test_recording import ros2_decode
from tests.shared.test_recording_rerun import entity_paths

pytestmark = pytest.mark.slow
RERUN = Path(sys.executable).parent / "rerun"


class StatsWatch:
    """Follows the recorder's own ServiceStats (counters 'received', 'written')."""

    def __init__(self, session: zenoh.Session) -> None:
        self.counters: dict[str, int] = {}
        self.sub = session.declare_subscriber("service/recorder/*/stats", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        self.counters = decode_message(ServiceStats, sample.payload.to_bytes()).counters

    def get(self, name: str) -> int:
        return self.counters.get(name, 0)


def wait_subscribed(pub: zenoh.Publisher, timeout: float = 20.0) -> bool:
    def matching() -> bool:
        status = pub.matching_status
        return bool(getattr(status, "matching", status))
    return wait_for(matching, timeout)


def frame(i: int, inline: bool) -> bytes:
    pos = np.sin(0.02 * i + np.arange(132) * 0.05)
    return encode_joint_state(JointState(ares.DOF_NAMES, pos, stamp=0.01 * i, seq=i, stream="ares"), names_inline=inline)


def read_mcap(path: Path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return list(reader.iter_messages()), list(reader.iter_metadata())


def test_recording_of_real_publishers_reads_back_exactly(router, bus, spawn, tmp_path):
    out, rrd = tmp_path / "run.mcap", tmp_path / "run.rrd"
    stats = StatsWatch(bus)
    rec = spawn("-m", "services.recorder", "--connect", router, "--mcap", str(out), "--rrd", str(rrd),
                "--stats-period-s", "0.1", "--chunk-seconds", "0.2", "--instance", "t1")
    block = zenoh.CongestionControl.BLOCK
    encodings = {keys.joint_states("ares"): JOINT_FRAME_ENCODING, keys.mocap_joint_states("cmu_02_05"): JOINT_FRAME_ENCODING,
                 keys.events("ares"): json_encoding(ControllerEvent), keys.recognition_batch("robot", "ares"):
                 json_encoding(RecognitionBatch), keys.recognition_events("robot", "ares", "jab"):
                 json_encoding(DecisionEvent), keys.prediction("robot", "ares", "jab"): json_encoding(Prediction),
                 "robot/ares/errors": json_encoding(ErrorReport), "robot/ares/unheard_of": zenoh.Encoding.ZENOH_BYTES}
    pubs = {k: bus.declare_publisher(k, congestion_control=block, encoding=e) for k, e in encodings.items()}
    assert all(wait_subscribed(p) for p in pubs.values()), rec.output()
    # by default the per-primitive results are not subscribed to (their batches are): a classifier
    # with --per-primitive matched publishes none for the recorder
    per_primitive = bus.declare_publisher(keys.recognition("robot", "ares", "jab"))
    time.sleep(0.2)
    assert not per_primitive.matching_status.matching
    per_primitive.undeclare()
    token = bus.liveliness().declare_token("service/fake/one")

    n = 300
    for i in range(n):
        pubs[keys.joint_states("ares")].put(frame(i, inline=i == 0))
        if i % 3 == 0:
            pubs[keys.mocap_joint_states("cmu_02_05")].put(frame(i, inline=True))
        if i % 10 == 9:  # the classifier's combined results, a run of 10 frames
            p = [[(i - k) / n] for k in range(9, -1, -1)]
            pubs[keys.recognition_batch("robot", "ares")].put(encode_message(RecognitionBatch(
                source="robot", stream="ares", instance="all", model="tracking", primitives=["jab"], counter=i // 10 + 1,
                seq=list(range(i - 9, i + 1)), stamp=[0.01 * k for k in range(i - 9, i + 1)],
                frames=list(range(i - 8, i + 2)), probability=p, log_likelihood_ratio=[[0.5]] * 10,
                decision=[[q[0] > 0.5] for q in p], phase=p)))
    pubs[keys.events("ares")].put(encode_message(ControllerEvent(kind="started", id="j1", primitive="jab", sim_time=1.0)))
    pubs[keys.events("ares")].put(encode_message(ControllerEvent(kind="finished", id="j1", primitive="jab", sim_time=1.8)))
    pubs[keys.recognition_events("robot", "ares", "jab")].put(encode_message(DecisionEvent(
        source="robot", stream="ares", primitive="jab", seq=170, stamp=1.7, decision=True, probability=0.9)))
    pubs[keys.prediction("robot", "ares", "jab")].put(encode_message(Prediction(
        source="robot", stream="ares", primitive="jab", seq=170, stamp=1.7, params=[0.4, 0.0, 1.4], phase=0.5,
        residual_rad=0.01, dofs=["r_elbow_x"], times=[1.8, 1.9], positions=[[0.1], [0.2]])))
    pubs["robot/ares/errors"].put(encode_message(ErrorReport(service="x", code="decode", detail="d", wall_time=time.time())))
    # bad input: a garbled joint frame, invalid JSON, a key nobody defined
    pubs[keys.joint_states("ares")].put(b"AJ\x01garbled")
    pubs[keys.events("ares")].put(b'{"kind": "exploded"}')
    pubs["robot/ares/unheard_of"].put(b"\x00\x01\x02")
    sent_good = n + 100 + 30 + 2 + 1 + 1 + 1
    assert wait_for(lambda: stats.get("received") >= sent_good + 3, 20), stats.counters
    assert rec.alive()  # bad input did not stop it
    # mocap frames carry seq 0, 3, 6, … (2 missing before each); the robot's frames are gap-free.
    # batches are numbered by their counter, gap-free
    assert wait_for(lambda: stats.get("seq_gaps") == 2 * 99, 5), stats.counters
    time.sleep(0.3)
    assert stats.get("seq_gaps") == 2 * 99, stats.counters
    token.undeclare()
    time.sleep(0.3)
    assert rec.terminate() == 0

    messages, meta = read_mcap(out)
    counts = Counter(ch.topic for _, ch, _ in messages)
    for key, expected in [(keys.joint_states("ares"), n), (keys.mocap_joint_states("cmu_02_05"), 100),
                          (keys.recognition_batch("robot", "ares"), 30), (keys.events("ares"), 2),
                          (keys.recognition_events("robot", "ares", "jab"), 1), (keys.prediction("robot", "ares", "jab"), 1),
                          ("robot/ares/errors", 1), ("_raw/robot/ares/joint_states", 1), ("_raw/robot/ares/events", 1),
                          ("_raw/robot/ares/unheard_of", 1)]:
        assert counts[key] == expected, (key, counts)
    schemas = {}
    for schema, channel, message in messages:
        if schema.name == "sensor_msgs/msg/JointState":
            assert (schema.encoding, channel.message_encoding) == ("ros2msg", "cdr")
        elif schema.name.startswith("foxglove."):
            assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
        else:
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            decode_message(RECORD_TYPES[schema.name], message.data)
            schemas.setdefault(schema.name, json.loads(schema.data))
            jsonschema.validate(json.loads(message.data), schemas[schema.name])
    robot = [m for _, ch, m in messages if ch.topic == keys.joint_states("ares")]
    frames = [ros2_decode(m.data) for m in robot]
    assert [m.sequence for m in robot] == list(range(n))  # order kept, nothing lost
    np.testing.assert_array_equal(frames[7].position, np.sin(0.02 * 7 + np.arange(132) * 0.05))
    assert robot[10].publish_time == 100_000_000 == frames[10].header.stamp.nanosec  # the frame's own (sim) time
    # log time = when each sample was published (its Zenoh timestamp): unique and in publishing order
    log_times = [m.log_time for m in robot]
    assert all(a < b for a, b in zip(log_times, log_times[1:])) and log_times[0] > 1.6e18
    origins = [json.loads(m.data) for _, ch, m in messages if ch.topic == "mocap/cmu_02_05/joint_states/origin"]
    assert len(origins) == 0  # these test frames name no source file
    # every bus topic's channel says how its payloads were encoded on Zenoh
    channel_encodings = {ch.topic: ch.metadata.get("zenoh_encoding") for _, ch, _ in messages}
    for key, encoding in encodings.items():
        topic = key if key != "robot/ares/unheard_of" else "_raw/" + key
        assert channel_encodings[topic] == str(encoding), (topic, channel_encodings[topic])
    # the robot and the mocap figure for Foxglove's 3D panel: a scene each and their poses (≤ 30 Hz)
    for base in ("robot/ares", "mocap/cmu_02_05"):
        assert counts[f"foxglove/{base}/scene"] == 1 and 1 <= counts[f"foxglove/{base}/transforms"] <= 100, counts
    # liveliness of our token (and the recorder's own) and the recorder's own stats were recorded
    live = [json.loads(m.data) for _, ch, m in messages if ch.topic == "service/fake/one"]
    assert [x["alive"] for x in live] == [True, False]
    assert counts["service/recorder/t1/stats"] >= 1
    assert schemas["ControllerEvent"] == json.loads(schema_bytes("ControllerEvent"))
    md = meta[0].metadata
    assert meta[0].name == "ares.recorder" and json.loads(md["config"])["chunk_seconds"] == 0.2
    assert "mcap" in json.loads(md["versions"])
    proc = subprocess.run([str(RERUN), "mcap", "check", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    # the same stream in Rerun: a valid .rrd with the robot, the mocap copy, lanes, joint plots, logs
    proc = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    paths = entity_paths(rrd)
    expected = {"/world/robot/ares/boxes", "/world/robot/ares/capsules", "/world/mocap/cmu_02_05/boxes",
                "/recognition/robot/ares/jab", "/joints/robot/ares/jab", "/joints/mocap/cmu_02_05/hook",
                "/log/events/ares", "/log/decisions/robot/ares", "/log/errors", "/log/raw", "/log/services",
                "/world/robot/ares/prediction/jab"}
    assert expected <= paths, expected - paths


def test_log_times_keep_the_publishers_spacing_from_the_first_frame(router, bus, spawn, tmp_path):
    """The recorder subscribes, then spends its first second or so setting up Rerun while frames
    queue; their log times must still be 10 ms apart (they were 'one log time' before)."""
    out = tmp_path / "t.mcap"
    rec = spawn("-m", "services.recorder", "--connect", router, "--mcap", str(out), "--rrd", str(tmp_path / "t.rrd"),
                "--keys", "robot/**", "--no-liveliness")
    pub = bus.declare_publisher(keys.joint_states("ares"), encoding=JOINT_FRAME_ENCODING,
                                congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_subscribed(pub), rec.output()
    for i in range(100):
        pub.put(frame(i, inline=i == 0))
        time.sleep(0.01)
    time.sleep(0.5)
    assert rec.terminate() == 0
    messages, _ = read_mcap(out)
    log_times = [m.log_time for _, ch, m in messages if ch.topic == keys.joint_states("ares")]
    assert len(log_times) == 100
    gaps = np.diff(log_times) / 1e6
    assert gaps.min() >= 9.5, gaps[:10]  # ≥ the publisher's 10 ms sleep between puts, from the first frame
    assert (log_times[-1] - log_times[0]) / 1e9 >= 0.99


def test_sigkill_then_recover_loses_at_most_one_chunk(router, bus, spawn, tmp_path):
    out = tmp_path / "killed.mcap"
    chunk_bytes = 64 * 1024
    stats = StatsWatch(bus)
    rec = spawn("-m", "services.recorder", "--connect", router, "--mcap", str(out), "--keys", "robot/**",
                "--no-liveliness", "--chunk-bytes", str(chunk_bytes), "--chunk-seconds", "30", "--stats-period-s", "0.05")
    pub = bus.declare_publisher(keys.joint_states("ares"), congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_subscribed(pub), rec.output()
    n = 1000
    for i in range(n):
        pub.put(frame(i, inline=i == 0))
        time.sleep(0.0005)
    # everything handed to the writer (in the open chunk or on disk), so only the open chunk is at stake
    assert wait_for(lambda: stats.get("written") >= n, 30), stats.counters
    os.kill(rec.proc.pid, signal.SIGKILL)
    rec.proc.wait(10)

    proc = subprocess.run([sys.executable, "-m", "services.recover", str(out)], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[2])
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not report["complete"]
    fixed = out.with_name("killed.recovered.mcap")
    messages, meta = read_mcap(fixed)
    robot = [m for _, ch, m in messages if ch.topic == keys.joint_states("ares")]
    seqs = [m.sequence for m in robot]
    assert report["messages"] == len(messages) and meta[0].name == "ares.recorder"
    assert seqs == list(range(len(seqs)))  # a gap-free prefix
    assert all(len(ros2_decode(m.data).position) == 132 for m in robot)
    frame_record = len(robot[0].data) + 31
    per_chunk = chunk_bytes // frame_record + 1
    assert n - per_chunk <= len(seqs) <= n, (len(seqs), per_chunk)  # at most the open chunk is lost
    check = subprocess.run([str(RERUN), "mcap", "check", str(fixed)], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr


def test_live_viewer_and_loopback_server(router, bus, spawn, tmp_path):
    """--rerun-connect streams into a running Rerun (here `rerun --save`), --rerun-serve listens on loopback."""
    import psutil
    import rerun_cli

    from tests.conftest import free_port

    viewer_port, serve_port = free_port(), free_port()
    live = tmp_path / "live.rrd"
    viewer = subprocess.Popen([str(Path(rerun_cli.__file__).parent / "rerun"), "--bind", "127.0.0.1", "--port",
                               str(viewer_port), "--save", str(live)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_for(lambda: any(c.laddr.port == viewer_port and c.status == psutil.CONN_LISTEN
                                    for c in psutil.Process(viewer.pid).net_connections()), 20)
        stats = StatsWatch(bus)
        rec = spawn("-m", "services.recorder", "--connect", router, "--mcap", "", "--stats-period-s", "0.1",
                    "--rerun-connect", f"rerun+http://127.0.0.1:{viewer_port}/proxy",
                    "--rerun-serve", "--rerun-port", str(serve_port))
        pub = bus.declare_publisher(keys.events("ares"), congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_subscribed(pub), rec.output()
        def listening() -> list[str]:
            return [c.laddr.ip for c in psutil.Process(rec.proc.pid).net_connections()
                    if c.status == psutil.CONN_LISTEN and c.laddr.port == serve_port]
        assert wait_for(lambda: bool(listening()), 30), rec.output()  # Rerun starts after the subscriptions
        assert listening() == ["127.0.0.1"]  # loopback only by default
        pub.put(encode_message(ControllerEvent(kind="rejected", id="x", primitive="jab", sim_time=0.5, code="out_of_range")))
        assert wait_for(lambda: stats.get("received") >= 1, 20)
        assert rec.terminate() == 0
        # `rerun --save` never writes a footer (it is only ever killed), so check the data, not the footer
        def arrived() -> bool:
            if not live.exists():
                return False
            ok = subprocess.run([str(RERUN), "rrd", "verify", "--check-footers", "false", str(live)],
                                capture_output=True).returncode == 0
            return ok and "/log/events/ares" in entity_paths(live)
        assert wait_for(arrived, 20)
    finally:
        viewer.kill()
        viewer.wait(10)


def test_hostile_times_seqs_and_layouts_cost_one_message_each(router, bus, spawn, tmp_path):
    """Findings 2, 5, 6: a JSON message timed 1e300 made `ares record` exit 1 within 0.2 s; 20,000
    frames each announcing a new layout took it from 84 to 522 MB; a frame with seq 2^62 corrupted
    the loss counters. Now each is a raw record (or a counted jump) and recording goes on."""
    out = tmp_path / "hostile.mcap"
    stats = StatsWatch(bus)
    gauges: dict[str, float] = {}
    bus.declare_subscriber("service/recorder/*/stats", lambda s: gauges.update(
        decode_message(ServiceStats, s.payload.to_bytes()).gauges))
    rec = spawn("-m", "services.recorder", "--connect", router, "--mcap", str(out), "--stats-period-s", "0.1",
                "--no-liveliness", "--instance", "h1")
    block = zenoh.CongestionControl.BLOCK
    pubs = {k: bus.declare_publisher(k, congestion_control=block) for k in (
        keys.events("ares"), keys.recognition_batch("robot", "ares"), "robot/ares/errors", keys.joint_states("ares"),
        keys.mocap_joint_states("flood"))}
    assert all(wait_subscribed(p) for p in pubs.values()), rec.output()
    huge = {"sim_time": 1e300}
    pubs[keys.events("ares")].put(json.dumps({"kind": "started", "id": "x", "primitive": "jab", **huge}).encode())
    pubs[keys.recognition_batch("robot", "ares")].put(json.dumps({
        "source": "robot", "stream": "ares", "instance": "all", "model": "tracking", "primitives": ["jab"], "counter": 1,
        "seq": [1], "stamp": [1e300], "frames": [1], "probability": [[0.5]], "log_likelihood_ratio": [[0.0]],
        "decision": [[False]], "phase": [[0.5]]}).encode())
    pubs["robot/ares/errors"].put(json.dumps({"service": "x", "code": "c", "detail": "d", "wall_time": 1e300}).encode())
    js = bytearray(frame(0, inline=True))
    js[16:24] = np.float64(1e300).tobytes()  # the stamp field of the header
    pubs[keys.joint_states("ares")].put(bytes(js))
    time.sleep(0.5)
    assert rec.alive(), rec.output()

    # joint frames: seq 0..9, then 2^40 (a jump, not 2^40 lost frames), then 2^62 (out of range)
    for i in range(10):
        pubs[keys.joint_states("ares")].put(frame(i, inline=i == 0))
    pubs[keys.joint_states("ares")].put(encode_joint_state(JointState(ares.DOF_NAMES, np.zeros(132), stamp=1.0,
                                                                      seq=2**40, stream="ares")))
    bad_seq = bytearray(frame(11, inline=False))
    bad_seq[8:16] = (2**62).to_bytes(8, "little")
    pubs[keys.joint_states("ares")].put(bytes(bad_seq))

    # a flood of layouts: 20,000 frames, each with names never seen before
    rss0 = None
    assert wait_for(lambda: "rss_mb" in gauges, 10)
    rss0 = gauges["rss_mb"]
    for i in range(20_000):  # paced, so what grows is what is kept, not a backlog in the queues
        names = tuple(f"j{i}_{k}" for k in range(8))
        pubs[keys.mocap_joint_states("flood")].put(encode_joint_state(JointState(names, np.zeros(8), stamp=0.01 * i,
                                                                                 seq=i, stream="flood")))
        if i % 500 == 499:
            time.sleep(0.15)
    assert wait_for(lambda: stats.get("received") >= 4 + 12 + 20_000, 120), stats.counters
    time.sleep(0.5)
    assert rec.alive()
    assert gauges["layouts_registered"] <= 1 + 64  # the Ares layout and at most MAX_LAYOUTS announced ones
    growth = gauges["rss_mb"] - rss0
    print(f"recorder RSS {rss0:.0f} -> {gauges['rss_mb']:.0f} MB over 20,000 new layouts")
    assert growth < 40, growth  # the red team measured +438 MB
    assert stats.get("seq_gaps") == 0 and stats.get("seq_jumps") == 1, stats.counters
    assert rec.terminate() == 0
    messages, _ = read_mcap(out)
    raw = Counter((ch.topic, json.loads(m.data)["error"]) for _, ch, m in messages if ch.topic.startswith("_raw/"))
    assert raw == {("_raw/robot/ares/events", "decode"): 1, ("_raw/recognition/robot/ares", "decode"): 1,
                   ("_raw/robot/ares/errors", "decode"): 1, ("_raw/robot/ares/joint_states", "bad_time"): 1,
                   ("_raw/robot/ares/joint_states", "bad_seq"): 1}, raw
    robot = [m for _, ch, m in messages if ch.topic == keys.joint_states("ares")]
    assert [m.sequence for m in robot] == [*range(10), 2**40 & 0xFFFFFFFF]  # MCAP's sequence is 32 bits
    assert ros2_decode(robot[-1].data).header.stamp.sec == 1
    assert sum(1 for _, ch, _ in messages if ch.topic == keys.mocap_joint_states("flood")) == 20_000  # none lost


def test_a_rerun_server_on_other_hosts_must_be_asked_for():
    """Finding 7: --rerun-bind 0.0.0.0 exposed the Rerun server with only an INFO line."""
    from services.recorder.config import RecorderConfig
    from shared.config import ConfigError

    with pytest.raises(ConfigError, match="no authentication"):
        RecorderConfig(rerun_serve=True, rerun_bind="0.0.0.0")
    with pytest.raises(ConfigError, match="no authentication"):
        RecorderConfig(rerun_serve=True, rerun_bind="192.168.1.5")
    assert RecorderConfig(rerun_serve=True, rerun_bind="0.0.0.0", rerun_allow_remote=True).rerun_bind == "0.0.0.0"
    assert RecorderConfig(rerun_serve=True, rerun_bind="127.0.0.1").rerun_bind == "127.0.0.1"


def test_gaps_in_a_block_are_counted_as_frame_by_frame():
    """The recorder's block bookkeeping (block_steps + seq_gap) counts what seq_gap frame by frame does."""
    from services.recorder.main import block_steps
    from shared import limits

    rng = np.random.default_rng(9)
    for trial in range(200):
        stored = {"a": int(rng.integers(0, 50))} if trial % 2 else {}
        keys_ = [str(k) for k in rng.choice(list("abc"), int(rng.integers(1, 60)))]
        seqs, nxt = [], {}
        for key in keys_:
            base = nxt.get(key, stored.get(key, 0) + 1)
            step = rng.choice([0, 1, 1, 1, 3, -5, limits.MAX_SEQ_GAP + 10])
            nxt[key] = max(0, base + int(step) - 1) + 1
            seqs.append(max(0, base + int(step) - 1))
        want_missing = want_jumps = 0
        seen = dict(stored)
        for key, seq in zip(keys_, seqs):
            missing, jumped = limits.seq_gap(seen.get(key), seq)
            want_missing, want_jumps = want_missing + missing, want_jumps + jumped
            seen[key] = seq
        odd, last = block_steps(keys_, seqs, stored.get)
        got = [limits.seq_gap(prev, seq) for _, prev, seq in odd]
        assert (sum(m for m, _ in got), sum(j for _, j in got)) == (want_missing, want_jumps)
        assert {**stored, **last} == seen
