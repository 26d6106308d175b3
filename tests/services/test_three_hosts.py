"""The system spread over three hosts that meet only through the router (docs/deploy.md):
network namespaces (tests/netns.py) joined by veth pairs, the router on the first, the simulator
and the controller on the second, a classifier and the recorder on the third, every service a
Zenoh client. A perform asked on the third host is executed on the second, recognized and recorded
on the third. Skipped, with the reason, when not root or without iproute2."""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from shared import keys
from tests.conftest import REPO, wait_for
from tests.shared.test_recording import ros2_decode

pytestmark = pytest.mark.slow
PY = sys.executable
ROUTER_B, ROUTER_C = "10.81.1.1", "10.81.2.1"  # the router host's address on each link


def test_perform_executed_recognized_and_recorded_across_three_hosts(hosts, spawn, tmp_path):
    router_host, robot_host, recognition_host = hosts.add(), hosts.add(), hosts.add()
    hosts.link(router_host, f"{ROUTER_B}/24", robot_host, "10.81.1.2/24")
    hosts.link(router_host, f"{ROUTER_C}/24", recognition_host, "10.81.2.2/24")
    # the robot and recognition hosts have no network path to each other: only through the router
    assert "10.81.2." not in robot_host.run("ip", "route").stdout
    assert "10.81.1." not in recognition_host.run("ip", "route").stdout

    router = spawn("-m", "services.router", "--listen", "tcp/0.0.0.0:7447", host=router_host)
    assert wait_for(lambda: "0.0.0.0:7447" in router_host.listening(), timeout=30), router.output()
    robot = ["--mode", "client", "--connect", f"tcp/{ROUTER_B}:7447"]
    recognition = ["--mode", "client", "--connect", f"tcp/{ROUTER_C}:7447"]
    mcap = tmp_path / "across.mcap"
    services = [
        spawn("-m", "services.simulator", *robot, host=robot_host),
        spawn("-m", "services.controller", *robot, host=robot_host),
        # the paper model: this test is about the hosts; the default tracking model loses the movements of
        # the simulator at realtime pace on a loaded machine (docs/classifier-service.md, known gaps)
        spawn("-m", "services.classifier", "jab", "--model", "paper", *recognition, host=recognition_host),
        spawn("-m", "services.recorder", "--mcap", str(mcap), "--keys", "robot/**", "recognition/**",
              "--no-liveliness", *recognition, host=recognition_host),
    ]
    ready = recognition_host.run(PY, "-m", "tests.services.await_services", *recognition, "--timeout-s", "90",
                                 "--tokens", "service/simulator/*", "service/controller/*", "service/classifier/jab",
                                 "service/recorder/*", cwd=REPO, timeout=120)
    assert ready.returncode == 0, ready.stdout + ready.stderr + "".join(s.output() for s in services if not s.alive())

    perform = recognition_host.run(PY, "-m", "services.perform", "jab", "--target", "0.56", "0.15", "1.47", "--wait",
                                   "--timeout-s", "30", *recognition, cwd=REPO, timeout=60)
    assert perform.returncode == 0, perform.stdout + perform.stderr
    reply, end = (json.loads(line) for line in perform.stdout.strip().splitlines())
    assert reply["accepted"] and end["kind"] == "finished" and end["id"] == reply["id"]
    # clients listen nowhere: only the router host has a listening socket
    assert robot_host.listening() == [] and recognition_host.listening() == []

    time.sleep(1.0)  # the movement's last results reach the recorder
    for service in reversed(services):
        assert service.terminate() == 0, service.output()
    assert router.terminate() == 0

    with open(mcap, "rb") as fh:
        messages = [(s, c, m) for s, c, m in make_reader(fh).iter_messages()]
    by_topic: dict[str, list] = {}
    for schema, channel, message in messages:
        by_topic.setdefault(channel.topic, []).append((schema, channel, message))
    # executed: the controller's events for this movement, on the robot's sim clock
    events = [json.loads(m.data) for _, _, m in by_topic[keys.events("ares")]]
    started = next(e["sim_time"] for e in events if e["id"] == reply["id"] and e["kind"] == "started")
    finished = next(e["sim_time"] for e in events if e["id"] == reply["id"] and e["kind"] == "finished")
    assert 0.2 < finished - started < 2.0
    # recorded: the robot's joint states (as sensor_msgs/msg/JointState) throughout the movement
    frames = [ros2_decode(m.data) for _, _, m in by_topic[keys.joint_states("ares")]]
    stamps = np.array([f.header.stamp.sec + f.header.stamp.nanosec * 1e-9 for f in frames])
    assert ((stamps >= started) & (stamps <= finished)).sum() >= 0.9 * (finished - started) * 100
    # recognized: the jab classifier on the third host said yes during the jab
    results = [json.loads(m.data) for _, _, m in by_topic[keys.recognition("robot", "ares", "jab")]]
    during = [r["decision"] for r in results if started <= r["stamp"] <= finished]
    assert len(during) >= 0.9 * (finished - started) * 100 and np.mean(during) > 0.5, (len(during), np.mean(during))
    # and every payload crossed the hosts saying what it is
    encodings = {topic: rows[0][1].metadata.get("zenoh_encoding") for topic, rows in by_topic.items()}
    assert encodings[keys.joint_states("ares")] == "application/vnd.ares.joint-frame"
    assert encodings[keys.joint_commands("ares")] == "application/vnd.ares.joint-frame"
    assert encodings[keys.events("ares")] == "application/json;ControllerEvent"
    assert encodings[keys.recognition("robot", "ares", "jab")] == "application/json;RecognitionResult"
    assert "foxglove/robot/ares/transforms" in by_topic and "foxglove/robot/ares/scene" in by_topic
