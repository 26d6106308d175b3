"""The controller service with the real simulator over Zenoh on loopback (multi-process tests).

One router (in this process), one simulator process (real-time pace, physics on) and one
controller process serve the whole module; the last test stops the controller with SIGTERM.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from services.controller.main import DEFAULT_PRIMITIVES
from shared import ares, keys
from shared.bus import client_config, open_router, open_session
from shared.codec import CodecError, JointState, decode_joint_state, decode_message, encode_joint_state, encode_message
from shared.messages import ControllerEvent, ErrorReport, PerformRequest
from shared.robot import Robot
from shared.control.client import perform
from tests.conftest import REPO, ServiceProcess, free_port, wait_for

TICK_S = 0.01  # the simulator's default publish rate is 100 Hz: one control tick


class Stack:
    """Router + simulator + controller, and a probe session that records states and events."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = open_router(self.endpoint)
        self.sim = ServiceProcess(["-m", "services.simulator", "--connect", self.endpoint])
        self.ctl = ServiceProcess(["-m", "services.controller", "--connect", self.endpoint, "--instance", "t1",
                                   "--max-queue", "6"])
        self.session = open_session(client_config(self.endpoint))
        self.lock = threading.Lock()
        self.events: list[ControllerEvent] = []
        self.errors: list[ErrorReport] = []
        self.states: dict[int, np.ndarray] = {}
        self.session.declare_subscriber(keys.events("ares"), self._on_event)
        self.session.declare_subscriber("service/controller/t1/errors", self._on_error)
        self.session.declare_subscriber(keys.joint_states("ares"), self._on_state)

    def _on_event(self, sample) -> None:
        with self.lock:
            self.events.append(decode_message(ControllerEvent, sample.payload.to_bytes()))

    def _on_error(self, sample) -> None:
        with self.lock:
            self.errors.append(decode_message(ErrorReport, sample.payload.to_bytes()))

    def _on_state(self, sample) -> None:
        try:
            s = decode_joint_state(sample.payload.to_bytes())
        except CodecError:  # the hostile frames one test sends
            return
        with self.lock:
            self.states[round(s.stamp / TICK_S)] = np.array(s.positions)

    def event(self, kind: str, rid: str = "") -> ControllerEvent | None:
        with self.lock:
            return next((e for e in self.events if e.kind == kind and (not rid or e.id == rid)), None)

    def wait_event(self, kind: str, rid: str = "", timeout: float = 15.0) -> ControllerEvent:
        assert wait_for(lambda: self.event(kind, rid) is not None, timeout), (kind, rid, self.ctl_output())
        return self.event(kind, rid)

    def wait_idle(self, timeout: float = 15.0) -> None:
        """Until the latest movement/posture event says the guard is held (nothing running)."""
        def idle() -> bool:
            with self.lock:
                last = next((e for e in reversed(self.events)
                             if e.kind in ("posture_achieved", "posture_lost", "started", "finished")), None)
            return last is not None and last.kind == "posture_achieved"
        assert wait_for(idle, timeout), self.ctl_output()

    def perform(self, **request):
        return perform(self.session, "ares", encode_message(PerformRequest(**request)), 10.0)

    def ctl_output(self) -> str:
        return "" if self.ctl.alive() else self.ctl.output()

    def close(self) -> None:
        self.session.close()
        for p in (self.ctl, self.sim):
            if p.alive():
                p.terminate()
        self.router.close()


@pytest.fixture(scope="module")
def stack():
    s = Stack()
    try:
        s.wait_event("posture_achieved", timeout=60)  # both processes up, robot in the guard
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load()


def test_jab_at_a_target_ends_with_the_fist_within_3cm(stack, robot):
    target = [0.55, 0.14, 1.50]
    reply = stack.perform(primitive="jab", target=target, duration_s=0.4, id="jab-1")
    assert reply is not None and reply.accepted and reply.id == "jab-1", reply
    finished = stack.wait_event("finished", "jab-1")
    tick = round(finished.sim_time / TICK_S)
    assert wait_for(lambda: tick in stack.states, 5)
    fist = robot.site_position("l_fist", stack.states[tick])
    assert np.linalg.norm(fist - np.array(target)) < 0.03


def test_every_primitive_runs_in_turn_for_its_duration(stack):
    """A request for every default primitive at once (the five of §IV and the robot's punch): each
    waits until the previous one ended and the guard is regained."""
    durations = {"hook": 0.5, "uppercut": 0.6, "elbow": 0.45, "shield": 0.3, "jab": 0.35, "punch": 0.25}
    assert sorted(durations) == sorted(DEFAULT_PRIMITIVES)
    for name, d in durations.items():
        reply = stack.perform(primitive=name, duration_s=d, id=f"all-{name}")
        assert reply.accepted and reply.duration_s == d, reply
    previous_end = None
    for name, d in durations.items():
        started = stack.wait_event("started", f"all-{name}")
        finished = stack.wait_event("finished", f"all-{name}")
        assert started.duration_s == d and finished.duration_s == d
        assert abs((finished.sim_time - started.sim_time) - d) <= TICK_S + 1e-6
        if previous_end is not None:  # the guard was achieved between the two movements
            with stack.lock:
                regained = [e for e in stack.events if e.kind == "posture_achieved"
                            and previous_end < e.sim_time <= started.sim_time]
            assert regained, f"{name} started at {started.sim_time} without the guard regained"
        previous_end = finished.sim_time


def test_bad_requests_get_specific_rejections_and_serving_goes_on(stack):
    cases = [
        (b"", "malformed"),
        (b"{oops", "malformed"),
        (b'{"primitive": "jab", "target": [0.5, 0.1]}', "malformed"),
        (b'{"primitive": "kick"}', "unknown_primitive"),
        (b'{"primitive": "jab", "target": [0.55, 0.9, 1.5]}', "out_of_range"),
        (b'{"primitive": "hook", "duration_s": -1}', "bad_duration"),
    ]
    for payload, code in cases:
        reply = perform(stack.session, "ares", payload, 10.0)
        assert reply is not None and not reply.accepted and reply.code == code, (payload, reply)
    reply = perform(stack.session, "ares", b'{"primitive": "jab", "target": [0.55, 0.9, 1.5]}', 10.0)
    assert "target_y in [" in reply.reason and "] m" in reply.reason  # the range is stated
    # queue full: 6 may wait behind the running one
    stack.wait_idle()
    replies = [stack.perform(primitive="shield", duration_s=0.3, id=f"q{i}") for i in range(8)]
    codes = [r.code for r in replies]
    assert codes[:7] == [None] * 7 and codes[7] == "queue_full", codes
    assert wait_for(lambda: any(e.code == "unknown_primitive" for e in stack.errors), 5)
    # garbage on joint_states is reported, not fatal
    stack.session.put(keys.joint_states("ares"), b"not a joint frame")
    assert wait_for(lambda: any(e.code == "decode" for e in stack.errors), 5)
    for i in range(7):
        stack.wait_event("finished", f"q{i}", timeout=30)
    assert stack.ctl.alive()


def test_perform_cli_prints_reply_and_finished_event(stack):
    proc = subprocess.run([sys.executable, "-m", "services.perform", "uppercut", "--duration", "0.4", "--wait",
                           "--id", "cli-1", "--connect", stack.endpoint], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    reply, event = (json.loads(line) for line in proc.stdout.strip().splitlines())
    assert reply["accepted"] and reply["id"] == "cli-1"
    assert event["kind"] == "finished" and event["id"] == "cli-1" and event["duration_s"] == 0.4
    rejected = subprocess.run([sys.executable, "-m", "services.perform", "jab", "--params", "9", "9", "9",
                               "--connect", stack.endpoint], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert rejected.returncode == 1 and json.loads(rejected.stdout)["code"] == "out_of_range"


def state_frame(stamp: float, seq: int = 0) -> bytes:
    """A joint_states frame of the Ares layout at the guard-ish zero pose, stamped as given (no checks)."""
    payload = bytearray(encode_joint_state(JointState(ares.DOF_NAMES, np.zeros(ares.DOF_COUNT), stamp=0.0, seq=seq,
                                                      stream="ares"), names_inline=False))
    struct.pack_into("<d", payload, 16, stamp)  # the codec would refuse to encode a bad stamp
    return bytes(payload)


def test_hostile_stamps_and_requests_change_nothing(stack):
    """Finding 3: a NaN stamp raised in the callback with no report; an infinite one made a movement
    vanish; a future one ended a 3 s jab after 0.51 s; an old one preempted it; a request nested
    1,000 levels deep got no reply. Finding 5: a 10 MB primitive name was echoed whole."""
    stack.wait_idle()
    reply = stack.perform(primitive="jab", duration_s=1.5, id="steady")
    assert reply.accepted, reply
    started = stack.wait_event("started", "steady")
    for stamp in (float("nan"), float("inf"), 1e300, -5.0, started.sim_time + 100.0, 0.05):
        stack.session.put(keys.joint_states("ares"), state_frame(stamp))
    finished = stack.wait_event("finished", "steady")
    assert abs(finished.sim_time - started.sim_time - 1.5) <= TICK_S + 1e-6  # neither cut short nor preempted
    assert stack.event("preempted", "steady") is None and stack.event("aborted", "steady") is None
    with stack.lock:
        assert all(e.sim_time < 1e6 for e in stack.events)  # no stamp of a bad frame was copied into an event
    assert wait_for(lambda: {"nan", "bad_time", "clock_jump"} <= {e.code for e in stack.errors}, 5), stack.errors
    with stack.lock:
        jumps = sum(e.count for e in stack.errors if e.code == "clock_jump")
    assert jumps == 2  # the future and the old stamp, each counted

    deep = b'{"primitive": "jab", "params": ' + b"[" * 1000 + b"]" * 1000 + b"}"
    reply = perform(stack.session, "ares", deep, 10.0)
    assert reply is not None and reply.code == "malformed" and "deeper" in reply.reason, reply
    huge = json.dumps({"primitive": "j" * 900_000, "id": "big"}).encode()
    reply = perform(stack.session, "ares", huge, 10.0)
    assert reply is not None and reply.code == "malformed" and reply.primitive == "" and len(reply.reason) < 1100, reply
    reply = perform(stack.session, "ares", b"x" * (3 << 19), 10.0)  # 1.5 MB: over the JSON limit, refused unread
    assert reply is not None and reply.code == "malformed" and "larger than the limit" in reply.reason, reply
    # 10 MB: over the transport's limit, dropped before the controller copies it (so, no reply)
    assert perform(stack.session, "ares", b"x" * (10 << 20), 2.0) is None
    stack.session.put(keys.joint_states("ares"), b"x" * (10 << 20))  # dropped by the transport (shared.limits)
    assert stack.ctl.alive()
    assert stack.perform(primitive="shield", duration_s=0.3, id="after").accepted  # still serving
    stack.wait_event("finished", "after")


def test_simulator_outage_aborts_the_movement_and_nothing_runs_late(stack):
    """Finding 4: with the simulator dead the movement never ended, and requests accepted meanwhile
    ran 6-10 s late once it came back."""
    stack.wait_idle()
    assert stack.perform(primitive="hook", duration_s=3.0, id="cut").accepted
    assert stack.perform(primitive="jab", duration_s=0.4, id="queued").accepted
    stack.wait_event("started", "cut")
    stack.sim.proc.kill()  # SIGKILL: no goodbye
    aborted = stack.wait_event("aborted", "cut", timeout=10)
    assert "no joint_states" in aborted.detail
    expired = stack.wait_event("expired", "queued", timeout=5)
    assert "late" in expired.detail
    refused = stack.perform(primitive="jab", id="during")
    assert refused is not None and not refused.accepted and refused.code == "not_ready", refused
    with stack.lock:
        before = len(stack.events)
    stack.sim = ServiceProcess(["-m", "services.simulator", "--connect", stack.endpoint])  # back, its clock from 0

    def regained() -> bool:
        with stack.lock:
            return any(e.kind == "posture_achieved" for e in stack.events[before:])
    assert wait_for(regained, 60), stack.ctl_output()
    assert stack.perform(primitive="jab", duration_s=0.4, id="back").accepted
    stack.wait_event("finished", "back", timeout=30)
    assert stack.event("started", "queued") is None and stack.event("started", "during") is None


def test_sigterm_mid_movement_exits_cleanly(stack):
    reply = stack.perform(primitive="hook", duration_s=3.0, id="long")
    assert reply.accepted
    stack.wait_event("started", "long")
    time.sleep(0.3)
    assert stack.ctl.terminate() == 0
    preempted = stack.wait_event("preempted", "long", timeout=5)
    assert "stopping" in preempted.detail
    assert stack.event("finished", "long") is None


def test_fast_simulator_durations_follow_sim_time():
    """With the simulator running faster than real time, movements still last D of *sim* time."""
    s = Stack.__new__(Stack)  # same probe, but the simulator in fast mode
    s.endpoint = f"tcp/127.0.0.1:{free_port()}"
    s.router = open_router(s.endpoint)
    s.ctl = ServiceProcess(["-m", "services.controller", "--connect", s.endpoint, "--instance", "fast"])
    s.sim = ServiceProcess(["-m", "services.simulator", "--connect", s.endpoint, "--pace", "fast"])
    s.session = open_session(client_config(s.endpoint))
    s.lock, s.events, s.errors, s.states = threading.Lock(), [], [], {}
    s.session.declare_subscriber(keys.events("ares"), s._on_event)
    try:
        wall = time.monotonic()
        for name in ("jab", "elbow"):
            assert s.perform(primitive=name, duration_s=0.5, id=f"fast-{name}").accepted
        for name in ("jab", "elbow"):
            started, finished = s.wait_event("started", f"fast-{name}", 60), s.wait_event("finished", f"fast-{name}", 60)
            assert abs((finished.sim_time - started.sim_time) - 0.5) <= TICK_S + 1e-6
        sim_span = s.event("finished", "fast-elbow").sim_time
        assert sim_span > time.monotonic() - wall  # sim time ran ahead of the wall clock
        assert s.ctl.terminate() == 0 and s.sim.terminate() == 0
    finally:
        s.close()
