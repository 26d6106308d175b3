"""``ares replay`` over real Zenoh (multi-process): every frame, in order, at the file's rate."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from shared import ares, keys
from shared.codec import decode_joint_state
from shared.mocap import read_motion
from shared.mocap.retarget import Retargeter
from tests.conftest import mocap_path, wait_for

CLIP = "cmu/asfamc/02_05.amc"  # 120 fps
BOXING = "other/Boxing_Toes.bvh"


@pytest.mark.slow
def test_replay_delivers_every_frame_in_order_at_the_file_rate(bus, router, spawn):
    received: list[tuple[float, object]] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        state = decode_joint_state(sample.payload.to_bytes())
        with lock:
            received.append((time.monotonic(), state))

    clip = mocap_path(CLIP)
    sub = bus.declare_subscriber(keys.mocap_joint_states("punch"), on_sample)
    rate = 1.5
    proc = spawn("-m", "services.replayer", str(clip), "--connect", router, "--stream", "punch",
                 "--start", "101", "--end", "400", "--rate", str(rate), "--stats-period-s", "0")
    assert wait_for(lambda: not proc.alive(), timeout=40), "replayer did not finish"
    assert proc.terminate() == 0, proc.output()
    sub.undeclare()

    frames = [s.frame for _, s in received]
    assert frames == list(range(101, 401)), (len(frames), frames[:5], frames[-5:])
    assert [s.seq for _, s in received] == list(range(300))
    first = received[0][1]
    assert first.names == ares.DOF_NAMES and first.source == "02_05.amc" and first.stream == "punch"
    assert first.stamp == pytest.approx(0.0) and received[-1][1].stamp == pytest.approx(299 / 120)
    # arrival rate: 300 frames at 120 fps x 1.5 = 180 Hz, within ±5 %
    span = received[-1][0] - received[0][0]
    assert 299 / span == pytest.approx(120 * rate, rel=0.05)
    # the positions are the retargeted clip's
    expected = Retargeter()(read_motion(clip), quality=False, start=100, end=400).q
    got = np.stack([s.positions for _, s in received])
    assert np.abs(got - expected).max() < 1e-12


@pytest.mark.slow
def test_replay_stops_cleanly_on_sigterm_while_looping(bus, router, spawn):
    boxing = mocap_path(BOXING)
    frames: list[int] = []
    sub = bus.declare_subscriber(keys.mocap_joint_states("box"),
                                 lambda sample: frames.append(decode_joint_state(sample.payload.to_bytes()).frame))
    proc = spawn("-m", "services.replayer", str(boxing), "--connect", router,
                 "--stream", "box", "--loop", "--start", "0", "--end", "49", "--rate", "4")
    # 50 frames at 400 Hz: wait for more than two passes, then stop it mid-loop
    assert wait_for(lambda: len(frames) > 120, timeout=40), (len(frames), proc.output())
    assert proc.alive()
    assert proc.terminate() == 0
    sub.undeclare()
    assert frames[:100] == list(range(50)) * 2


def test_replay_rejects_a_corrupt_file_with_file_and_line(tmp_path, spawn):
    bad = tmp_path / "cut.bvh"
    text = mocap_path(BOXING).read_text()
    bad.write_text(text.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation", 1))
    proc = spawn("-m", "services.replayer", str(bad), "--connect", "tcp/127.0.0.1:1")
    assert wait_for(lambda: not proc.alive(), timeout=20)
    assert proc.proc.returncode == 2
    out = proc.output()
    # file:line of the damaged CHANNELS line and what was wrong, on stderr's one-line summary
    assert f"ares replay: {bad}:10: CHANNELS of Ab: unknown channel 'JOINT'" in out, out


@pytest.mark.slow
def test_replay_of_a_recording_republishes_the_robot_frames_as_a_second_stream(bus, router, spawn, tmp_path):
    from shared.recording.joint_streams import write_joint_states

    rng = np.random.default_rng(9)
    q = rng.uniform(-1, 1, (40, ares.DOF_COUNT))
    path = write_joint_states(tmp_path / "run.mcap", 5.0 + np.arange(40) / 100, q)
    received = []
    sub = bus.declare_subscriber(keys.mocap_joint_states("copy"),
                                 lambda sample: received.append(decode_joint_state(sample.payload.to_bytes())))
    proc = spawn("-m", "services.replayer", str(path), "--connect", router, "--stream", "copy", "--start", "10",
                 "--stats-period-s", "0")
    assert wait_for(lambda: not proc.alive(), timeout=30), "replayer did not finish"
    assert proc.terminate() == 0, proc.output()
    sub.undeclare()
    assert [s.frame for s in received] == list(range(10, 40))  # the recorded seqs
    assert received[0].stamp == pytest.approx(0.0) and received[-1].stamp == pytest.approx(0.29)
    assert received[0].source == "run.mcap"
    assert np.abs(np.stack([s.positions for s in received]) - q[10:]).max() == 0.0
