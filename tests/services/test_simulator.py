"""The simulator: physics and command checks in-process, then the real service over real Zenoh.

The test marked ``slow`` starts a real ``python -m services.simulator`` process against a Zenoh
router in this process and talks to it with a real peer session.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh
from mcap_ros2._dynamic import generate_dynamic

from services.simulator.main import SimConfig, Simulator
from shared.pacing import CommandGate, Pacer
from shared.physics import CommandError, Physics
from shared import ares, keys, ros2
from shared.codec import (FLAG_NAMES, JointCommand, LayoutRegistry, decode_joint_state, decode_message,
                          encode_joint_command)
from shared.config import ConfigError
from shared.messages import ErrorReport
from tests.conftest import wait_for


def command(stamp: float = 0.0, **targets: float) -> JointCommand:
    return JointCommand(tuple(targets), np.array(list(targets.values()), dtype=float), stamp=stamp)


# ------------------------------------------------------------------------------ in-process
@pytest.fixture(scope="module")
def physics() -> Physics:
    return Physics.load()


@pytest.mark.parametrize("cmd, code", [
    (JointCommand(("r_elbow_z", "nose_x"), np.array([0.1, 0.2])), "unknown_joint"),
    (JointCommand(("r_elbow_z", "r_elbow_z"), np.array([0.1, 0.2])), "duplicate_joint"),
    (JointCommand(("r_elbow_z",), np.array([0.1, 0.2])), "wrong_length"),
    (JointCommand(("r_elbow_z",), np.array([np.nan])), "nan"),
    (JointCommand(("r_elbow_z",), np.array([-1.0])), "out_of_limits"),  # right elbow flexes positive
    (JointCommand(("l_knee_y",), np.array([3.0])), "out_of_limits"),
    (JointCommand(("r_elbow_z",), np.array([0.5]), kp=np.array([-5.0])), "bad_gain"),
    (JointCommand((), np.array([])), "empty"),
])
def test_bad_commands_are_rejected_with_a_code(physics: Physics, cmd: JointCommand, code: str):
    with pytest.raises(CommandError) as info:
        physics.validate(cmd)
    assert info.value.code == code and info.value.detail


def test_targets_move_the_joints_and_a_rejected_command_changes_nothing():
    physics = Physics.load()
    physics.set_targets(physics.validate(command(r_elbow_z=1.2, l_shoulder_x=-0.6, neck_z=0.3)))
    before = physics.targets()
    with pytest.raises(CommandError):
        physics.validate(command(r_elbow_z=0.3, l_knee_y=9.0))  # one bad target rejects the lot
    assert np.array_equal(physics.targets(), before)
    assert physics.step_until(1.0) == round(1.0 / physics.timestep)
    assert np.isclose(physics.time, 1.0)
    q, qd = physics.state()
    idx = [ares.DOF_NAMES.index(n) for n in ("r_elbow_z", "l_shoulder_x", "neck_z")]
    assert np.allclose(q[idx], [1.2, -0.6, 0.3], atol=0.01)
    assert np.abs(np.delete(q, idx)).max() < 0.02 and np.abs(qd).max() < 0.2


def test_gain_override_changes_the_servo():
    soft, stiff = Physics.load(), Physics.load()
    i = ares.DOF_NAMES.index("r_shoulder_x")
    soft.set_targets(soft.validate(JointCommand(("r_shoulder_x",), np.array([0.8]), kp=np.array([soft.default_kp[i] * 0.05]))))
    stiff.set_targets(stiff.validate(command(r_shoulder_x=0.8)))
    soft.step_until(0.15)
    stiff.step_until(0.15)
    assert soft.state()[0][i] < 0.5 * stiff.state()[0][i]


def test_free_floating_base_reacts_to_the_arms():
    physics = Physics.load(free_floating=True)
    assert physics.model.nq == 139
    physics.set_targets(physics.validate(command(r_shoulder_z=1.2, r_elbow_z=1.5)))
    physics.step_until(0.5)
    assert physics.is_finite()
    base_quat = physics.data.qpos[3:7]
    assert not np.allclose(base_quat, [1, 0, 0, 0], atol=1e-4)  # the torso twists back: momentum conserved
    assert abs(physics.data.qpos[2] - 1.0) < 0.05  # gravity-compensated: it floats in place


def test_pacer_schedules_against_an_absolute_start():
    now = [100.0]
    pacer = Pacer(max_lag_s=0.5, clock=lambda: now[0])
    for k in range(1, 1001):  # each frame's work overshoots its deadline by 3 ms
        wait = pacer.wait_s(k * 0.01)
        now[0] += max(wait, 0.0) + 0.003
    assert abs(pacer.drift_s(10.0) + 0.003) < 1e-9  # error stays one overshoot, not 1000 of them
    now[0] += 2.0  # suspended: rebase instead of bursting to catch up
    assert pacer.wait_s(10.01) == 0.0 and pacer.rebases == 1
    assert pacer.wait_s(10.02) > 0


def test_command_gate_waits_for_the_tick_command():
    gate = CommandGate()
    assert not gate.wait(0.0, timeout_s=0.01)  # nothing arrived yet
    gate.arrived(0.0)
    assert gate.wait(0.0, timeout_s=0.0)
    assert not gate.wait(0.01, timeout_s=0.01)  # a command for an earlier tick does not open a later one
    threading.Timer(0.05, gate.arrived, args=(0.02,)).start()
    t0 = time.monotonic()
    assert gate.wait(0.01, timeout_s=5.0) and time.monotonic() - t0 < 2.0  # a later stamp opens it too
    gate.arrived(0.005)  # late commands never move it back
    assert gate.latest() == 0.02 and gate.arrivals == 3


def test_lockstep_steps_only_when_each_frame_is_answered(bus, router):
    """In-process lockstep simulator against a 'controller' session that answers every frame after
    a delay: no frame is published before the previous one's command, answers are applied before
    the next step, and a frame nobody answers costs exactly one timeout."""
    frames: list = []
    lock = threading.Lock()
    pub = bus.declare_publisher(keys.joint_commands("lockbot"))
    answer = {"skip": 7, "delay": 0.01}

    def on_state(sample):
        s = decode_joint_state(sample.payload.to_bytes())
        with lock:
            frames.append((time.monotonic(), s))
        if s.seq == answer["skip"]:
            return  # never answered: the simulator must time out once and step on
        time.sleep(answer["delay"])
        target = 0.02 * (s.seq + 1)  # a new elbow target per tick
        pub.put(encode_joint_command(JointCommand(("r_elbow_z",), np.array([target]), stamp=s.stamp, seq=s.seq)))

    bus.declare_subscriber("robot/lockbot/joint_states", on_state)
    cfg = SimConfig(connect=[router], robot="lockbot", lockstep=True, duration_s=0.3, instance="lock1",
                    lockstep_timeout_s=0.5, stats_period_s=0.0)
    sim = Simulator(cfg)
    t0 = time.monotonic()
    result = []
    thread = threading.Thread(target=lambda: result.append(sim.run()))
    thread.start()
    thread.join(60)
    wall = time.monotonic() - t0
    assert result == [0]
    assert wait_for(lambda: len({f.seq for _, f in frames}) == 31, timeout=5)
    with lock:
        got = list(frames)
    seqs = [f.seq for _, f in got]
    assert sorted(set(seqs)) == list(range(31)) and seqs == sorted(seqs)  # frame 0 may repeat, nothing else
    arrival = {f.seq: t for t, f in reversed(got)}
    gaps = np.diff([arrival[k] for k in range(31)])
    assert np.all(gaps >= answer["delay"] * 0.9)  # each frame waited for the previous one's answer
    assert gaps[answer["skip"]] >= cfg.lockstep_timeout_s * 0.9  # the unanswered frame: one timeout
    assert sim.counters["lockstep_timeouts"] == 1 and wall >= cfg.lockstep_timeout_s
    # the answer to frame k (target 0.02 (k+1)) drove the step k -> k+1: the elbow moves toward it
    elbow = ares.DOF_NAMES.index("r_elbow_z")
    q = {f.seq: f.positions[elbow] for _, f in got}
    assert all(q[k + 1] > q[k] for k in range(0, 25) if k != answer["skip"])


def test_config_is_checked():
    with pytest.raises(ConfigError):
        SimConfig(pace="slow")
    with pytest.raises(ConfigError):
        SimConfig(rate_hz=0.0)
    with pytest.raises(ConfigError, match="physics rate"):
        Simulator(SimConfig(rate_hz=1000.0))
    with pytest.raises(ConfigError, match="lockstep_timeout_s"):
        SimConfig(lockstep=True, lockstep_timeout_s=0.0)
    with pytest.raises(ConfigError, match="ros_key"):
        SimConfig(ros_key="ares/*")
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="max_command_age_s"):
            SimConfig(max_command_age_s=bad)


def test_stale_and_replayed_commands_are_rejected_counted_and_the_targets_kept(bus, router):
    """A command stamped more than --max-command-age-s (default 0.5 s) of sim time before the newest
    frame — delayed on the way, or a good command replayed later — is rejected as ``stale``, reported
    and counted; the robot keeps its last good targets and fresh commands still apply. In-process
    real-time simulator, real MuJoCo, over a real Zenoh router."""
    states, errors = [], []
    bus.declare_subscriber(keys.joint_states("agebot"), lambda s: states.append(decode_joint_state(s.payload.to_bytes())))
    bus.declare_subscriber("robot/agebot/errors", lambda s: errors.append(decode_message(ErrorReport, s.payload.to_bytes())))
    pub = bus.declare_publisher(keys.joint_commands("agebot"))
    cfg = SimConfig(connect=[router], robot="agebot", instance="age1", stats_period_s=0.0)
    assert cfg.max_command_age_s == 0.5
    sim = Simulator(cfg)
    thread = threading.Thread(target=sim.run)
    thread.start()
    elbow = ares.DOF_NAMES.index("r_elbow_z")
    try:
        assert wait_for(lambda: states and states[-1].stamp >= 1.2, timeout=30)
        good = encode_joint_command(JointCommand(("r_elbow_z",), np.array([1.0]), stamp=states[-1].stamp, seq=1))
        pub.put(good)
        assert wait_for(lambda: sim.counters["commands"] == 1, timeout=5)
        assert sim.physics.targets()[elbow] == 1.0
        # delayed: it answers a frame 1 s before the newest one
        newest = states[-1].stamp
        pub.put(encode_joint_command(JointCommand(("r_elbow_z",), np.array([0.2]), stamp=newest - 1.0, seq=2)))
        assert wait_for(lambda: sim.counters["error.stale"] == 1, timeout=5)
        # replayed: the good command again, once more than the bound of sim time has passed
        assert wait_for(lambda: states[-1].stamp > newest + 0.8, timeout=10)
        pub.put(good)
        assert wait_for(lambda: sim.counters["error.stale"] == 2, timeout=5)
        assert sim.counters["commands"] == 1 and sim.physics.targets()[elbow] == 1.0  # last good targets kept
        assert wait_for(lambda: any(e.code == "stale" for e in errors), timeout=5)
        report = next(e for e in errors if e.code == "stale")
        assert report.service == "simulator" and report.key == "robot/agebot/joint_commands"
        assert "older than the newest frame" in report.detail and "--max-command-age-s 0.5" in report.detail
        assert wait_for(lambda: abs(states[-1].positions[elbow] - 1.0) < 0.02, timeout=5)  # held at 1.0
        # a fresh command still applies
        pub.put(encode_joint_command(JointCommand(("r_elbow_z",), np.array([0.6]), stamp=states[-1].stamp, seq=3)))
        assert wait_for(lambda: sim.counters["commands"] == 2, timeout=5)
        assert sim.physics.targets()[elbow] == 0.6 and sim.counters["error.stale"] == 2
        # from the future (a controller still on a previous run's clock): applied (docs/reliability.md,
        # known gaps), but as an answer to lockstep's waits it counts for no frame not sent yet
        pub.put(encode_joint_command(JointCommand(("r_elbow_z",), np.array([0.7]), stamp=states[-1].stamp + 50.0,
                                                  seq=4)))
        assert wait_for(lambda: sim.counters["commands"] == 3, timeout=5)
        assert sim.gate.latest() <= states[-1].stamp + 0.5  # not 50 s ahead
    finally:
        sim.stop()
        thread.join(30)
    assert not thread.is_alive()


def test_a_command_is_stale_only_when_its_frame_is_old_in_sim_and_in_wall_time():
    """The bound is configurable, 0 turns it off; a frame old in sim time but published just now
    (--pace fast: sim time races ahead) or published long ago but no older in sim time (lockstep
    waiting for its command) is not stale."""
    strict, off = Simulator(SimConfig(max_command_age_s=0.05)), Simulator(SimConfig(max_command_age_s=0.0))
    assert strict.command_age_s(0.0) is None and off.command_age_s(0.0) is None  # before any frame: every age
    for sim in (strict, off):  # real time: a frame every 10 ms of sim and wall time, up to 10 s
        for k in range(1001):
            sim.note_published(k * 0.01, 100.0 + k * 0.01)
    assert strict.command_age_s(9.96) is None and strict.command_age_s(10.0) is None
    assert strict.command_age_s(9.9) == pytest.approx(0.1) and strict.command_age_s(0.0) == pytest.approx(10.0)
    assert off.command_age_s(0.0) is None  # 0: any age is accepted
    fast = Simulator(SimConfig(max_command_age_s=0.05))
    for k in range(1001):  # 10 s of sim time in 0.1 s of wall time
        fast.note_published(k * 0.01, 100.0 + k * 0.0001)
    assert fast.command_age_s(9.5) is None  # 0.5 s behind in sim time, but published 5 ms ago
    assert fast.command_age_s(5.5) is None  # 45 ms ago: within the bound
    assert fast.command_age_s(4.0) == pytest.approx(6.0)  # 60 ms ago: over it, and 6 s behind
    fast.note_published(10.01, 101.0)  # a second later
    assert fast.command_age_s(9.5) == pytest.approx(0.51)
    lockstep = Simulator(SimConfig(max_command_age_s=0.05))
    lockstep.note_published(0.0, 100.0)
    lockstep.note_published(0.01, 105.0)  # frame 1 waited 5 s for its command: sim time stood still
    assert lockstep.command_age_s(0.01) is None and lockstep.command_age_s(0.0) is None


def test_fast_mode_runs_a_fixed_sim_duration(bus, router):
    """Fast mode in-process: exactly duration × rate + 1 frames, stamps on the sim clock, exit 0."""
    frames, ros = [], []
    bus.declare_subscriber("robot/fastbot/joint_states", lambda s: frames.append(decode_joint_state(s.payload.to_bytes())))
    bus.declare_subscriber("fastbot/joint_states", lambda s: ros.append((str(s.encoding), s.payload.to_bytes())))
    cfg = SimConfig(connect=[router], robot="fastbot", pace="fast", duration_s=2.0, rate_hz=50.0, instance="fast1",
                    stats_period_s=0.0, ros_key="fastbot/joint_states")
    sim = Simulator(cfg)
    result = []  # no sleep here: the simulator itself waits until our subscriber matches
    thread = threading.Thread(target=lambda: result.append(sim.run()))
    thread.start()
    thread.join(60)
    assert result == [0]
    assert wait_for(lambda: len(frames) == 101, timeout=5), (len(frames), sorted(set(range(101)) - {f.seq for f in frames}))
    stamps = np.array([f.stamp for f in frames])
    assert np.allclose(stamps, np.arange(101) * 0.02)
    assert [f.seq for f in frames] == list(range(101)) and frames[0].stream == "fastbot"
    # --ros-key: the same frames as ROS 2 sensor_msgs/msg/JointState, for ROS users on the bus
    assert wait_for(lambda: len(ros) == 101, timeout=5), len(ros)
    assert {encoding for encoding, _ in ros} == {"application/cdr;sensor_msgs/msg/JointState"}
    decode = generate_dynamic(ros2.JOINT_STATE, ros2.definition().decode())[ros2.JOINT_STATE]
    msg = decode(ros[50][1])
    assert msg.name == list(frames[50].names) and list(msg.position) == frames[50].positions.tolist()
    assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 0  # sim time 1.0 s


# ------------------------------------------------------------------------------ real process
@pytest.mark.slow
def test_simulator_process_commands_errors_and_sigterm(bus, router, spawn):
    states, errors, alive = [], [], set()
    lock = threading.Lock()
    fresh = LayoutRegistry()  # decodes only with names the simulator announced inline

    def on_state(sample):
        arrived = time.monotonic()
        with lock:
            states.append((arrived, decode_joint_state(sample.payload.to_bytes())))

    def on_token(sample):
        (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(str(sample.key_expr))

    bus.declare_subscriber(keys.joint_states("ares"), on_state)
    bus.declare_subscriber("robot/ares/errors", lambda s: errors.append(decode_message(ErrorReport, s.payload.to_bytes())))
    bus.liveliness().declare_subscriber("service/**", on_token, history=True)
    proc = spawn("-m", "services.simulator", "--connect", router, "--instance", "t1", "--stats-period-s", "0.5")
    assert wait_for(lambda: len(states) > 150, timeout=40), proc.output()
    assert "service/simulator/t1" in alive

    with lock:
        first = states[-100:]
    frame = first[-1][1]
    assert frame.names == ares.DOF_NAMES and frame.positions.shape == (132,) and frame.velocities.shape == (132,)
    assert frame.stream == "ares"
    seqs = [s.seq for _, s in first]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost on loopback
    assert np.allclose(np.diff([s.stamp for _, s in first]), 0.01)  # sim time at 100 Hz
    wall = first[-1][0] - first[0][0]
    assert 0.8 < (first[-1][1].stamp - first[0][1].stamp) / wall < 1.25  # real time, roughly
    # names inline about once a second (every 100th frame), so a fresh registry can learn them
    inline = []
    sub = bus.declare_subscriber(keys.joint_states("ares"), lambda s: inline.append(s.payload.to_bytes()))
    assert wait_for(lambda: len(inline) >= 250, timeout=10)
    sub.undeclare()
    with_names = [p for p in inline if p[4] & FLAG_NAMES]  # byte 4 of the header holds the flags
    assert 2 <= len(with_names) <= 3
    seqs = [decode_joint_state(p, fresh).seq for p in with_names]
    assert all(b - a == 100 for a, b in zip(seqs, seqs[1:]))
    assert decode_joint_state(inline[-1], fresh).names == ares.DOF_NAMES

    # a command for a few joints moves them, visibly within 0.5 s
    pub = bus.declare_publisher(keys.joint_commands("ares"))
    targets = {"r_elbow_z": 1.0, "l_shoulder_x": -0.5, "neck_z": 0.3}
    idx = [ares.DOF_NAMES.index(n) for n in targets]
    goal = np.array(list(targets.values()))
    sent = time.monotonic()
    pub.put(encode_joint_command(command(states[-1][1].stamp, **targets)))  # answers the newest frame, as a controller

    def moved_at() -> float | None:
        with lock:
            for arrived, s in states:
                if arrived >= sent and np.all(np.abs(s.positions[idx]) > 0.05 * np.abs(goal)):
                    return arrived
        return None

    assert wait_for(lambda: moved_at() is not None, timeout=5)
    assert moved_at() - sent < 0.5
    assert wait_for(lambda: np.allclose(states[-1][1].positions[idx], goal, atol=0.02), timeout=5)

    # every kind of bad command: an error report, the process lives on, the targets stay
    good = encode_joint_command(command(r_wrist_x=0.2))
    bad = {
        "decode": b"\x00garbage",
        "wrong_length": good[:-8],
        "unknown_joint": encode_joint_command(command(r_elbow_z=0.5, tail_x=0.1)),
        "unknown_layout": encode_joint_command(command(r_elbow_z=0.5, r_wrist_y=0.1, l_toes_z=0.0), names_inline=False),
        "nan": encode_joint_command(command(r_elbow_z=float("nan"))),
        "out_of_limits": encode_joint_command(command(r_elbow_z=-1.0)),
        "bad_gain": encode_joint_command(JointCommand(("r_elbow_z",), np.array([0.5]), kp=np.array([0.0]))),
    }
    for code, payload in bad.items():
        pub.put(payload)
        assert wait_for(lambda: any(e.code == code for e in errors), timeout=5), (code, [e.code for e in errors])
    report = next(e for e in errors if e.code == "out_of_limits")
    assert report.service == "simulator" and report.key == "robot/ares/joint_commands" and "r_elbow_z" in report.detail
    # a burst: folded into a report a second, whose counts add up to every rejection (finding 6: 230
    # rejected, the reports carried 124)
    for _ in range(230):
        pub.put(bad["out_of_limits"])
    rejected = lambda: sum(e.count for e in errors if e.code == "out_of_limits")  # noqa: E731
    assert wait_for(lambda: rejected() == 231, timeout=10), rejected()
    time.sleep(1.2)
    assert rejected() == 231
    assert proc.alive()
    time.sleep(0.5)
    with lock:
        latest = states[-1]
    assert latest[0] > time.monotonic() - 0.2  # still publishing
    assert np.allclose(latest[1].positions[idx], goal, atol=0.02)  # last good targets held

    assert proc.terminate() == 0
    assert wait_for(lambda: "service/simulator/t1" not in alive, timeout=10)
