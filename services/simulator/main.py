"""``ares sim``: Ares in MuJoCo on the bus. Subscribes ``robot/{robot}/joint_commands`` (targets
for any subset of DOFs, by name), steps physics at the model timestep, and publishes
``robot/{robot}/joint_states`` (all 132 positions and velocities, stamp = sim time) at
``--rate-hz``. Bad commands are reported on ``robot/{robot}/errors`` and ignored.

A command is stamped with the sim time of the frame it answers (the controller's tick). It is
stale — delayed on the way, or an old command replayed — when that frame is more than
``--max-command-age-s`` (0.5 s) old both in sim time (behind the newest published frame) and in
wall time (published that long ago): rejected (``stale``, counted in ``error.stale``; checked
after the command's own checks), the robot keeps its last good targets. Both, so that neither a
lockstep frame that waits long for its command (sim time stands still: the run stays
deterministic) nor ``--pace fast`` (sim time races ahead of any controller) makes timely commands
stale. 0 turns the check off.

Sim time drives everything: in ``--pace realtime`` each frame's sim time is due at a wall time
computed from one absolute start (no drift accumulation); ``--pace fast`` steps as fast as it can
(blocking rather than dropping frames when the bus is congested). Sim time 0 starts once a
joint_states subscriber matches, or after ``--wait-subscriber-s``, so the first frames are not lost.

``--lockstep``: after publishing frame k the simulator waits for the controller's command for it
(the first command stamped ≥ frame k's sim time, :class:`shared.pacing.CommandGate`) before it
steps on, or for ``--lockstep-timeout-s`` (counted in ``lockstep_timeouts``). So a run with physics
goes at the speed of simulator + controller, and is deterministic for a given command sequence.
Frame 0 is published again every 0.2 s until its command comes (a controller that subscribes late
still gets it), for up to ``--wait-subscriber-s``; consumers see its ``seq`` 0 repeated.

Run: ``ares sim --connect tcp/127.0.0.1:7447 [--pace fast | --lockstep] [--free-floating] [--rate-hz 100]``
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

from shared import ares, keys, ros2
from shared.codec import (JOINT_FRAME_ENCODING, CodecError, JointState, LayoutAnnouncer, NonFiniteError, UnknownLayoutError,
                          decode_joint_command, encode_joint_state)
from shared.config import ConfigError, ServiceConfig, load_config
from shared.service import Service

from shared.pacing import CommandGate, Pacer
from shared.physics import CommandError, Physics

LOCKSTEP_POLL_S = 0.05  # longest single wait for a command, so SIGTERM is noticed quickly
FRAME0_REPEAT_S = 0.2  # in lockstep, frame 0 is published again this often until its command comes
MAX_RECENT_FRAMES = 100_000  # publish times kept for the command-age check (fast mode: ~10 s of frames)


@dataclass
class SimConfig(ServiceConfig):
    """Simulate Ares, the 132-DOF humanoid, in MuJoCo on the bus.

    Takes joint targets on robot/{robot}/joint_commands, steps the physics and publishes every
    joint's position and velocity on robot/{robot}/joint_states at --rate-hz, stamped with sim
    time. --pace realtime follows the wall clock; --pace fast runs as fast as the machine allows.
    Sim time starts when something subscribes to joint_states (or after --wait-subscriber-s).

    examples:
      ares sim
      ares sim --pace fast --duration-s 10
      ares sim --ros-key ares/joint_states          # also as sensor_msgs/msg/JointState for ROS 2
      ares sim --mode client --connect tcp/router-host:7447
    """

    rate_hz: float = field(default=100.0, metadata={"help": "joint_states publish rate in sim time, Hz"})
    pace: str = field(default="realtime", metadata={"help": "realtime (paced to the wall clock) or fast (as fast as possible)",
                                                     "choices": ["realtime", "fast"]})
    free_floating: bool = field(default=False, metadata={"help": "free joint on the pelvis instead of fixing it to the world"})
    model: str | None = field(default=None, metadata={"help": "MJCF path (default models/robots/ares.xml)"})
    velocities: bool = field(default=True, metadata={"help": "include joint velocities in joint_states"})
    names_every_s: float = field(default=1.0, metadata={"help": "send joint names inline this often (s of sim time)"})
    duration_s: float = field(default=0.0, metadata={"help": "stop after this much sim time (0 = run until SIGTERM)"})
    wait_subscriber_s: float = field(default=5.0, metadata={
        "help": "before sim time starts, wait up to this long for a joint_states subscriber (0 = start at once)"})
    lockstep: bool = field(default=False, metadata={
        "help": "step only when the controller's command for the last published frame has arrived (overrides pace)"})
    lockstep_timeout_s: float = field(default=2.0, metadata={
        "help": "in lockstep, step on anyway after waiting this long for a frame's command (counted)"})
    max_command_age_s: float = field(default=0.5, metadata={
        "help": "reject a joint command stamped more than this much sim time before the newest published "
                "frame (stale: delayed or replayed); 0 = accept any age"})
    ros_key: str | None = field(default=None, metadata={
        "help": "also publish every frame as ROS 2 sensor_msgs/msg/JointState (CDR) on this key, e.g. "
                "ares/joint_states, which zenoh-bridge-ros2dds offers as the ROS topic /ares/joint_states",
        "metavar": "KEY"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.pace not in ("realtime", "fast"):
            raise ConfigError(f"pace must be realtime or fast, got {self.pace!r}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not (self.names_every_s > 0):
            raise ConfigError("names_every_s must be > 0")
        if not (self.duration_s >= 0):
            raise ConfigError("duration_s must be ≥ 0")
        if not (self.wait_subscriber_s >= 0):
            raise ConfigError("wait_subscriber_s must be ≥ 0")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s > 0):
            raise ConfigError(f"lockstep_timeout_s must be > 0, got {self.lockstep_timeout_s}")
        if not (math.isfinite(self.max_command_age_s) and self.max_command_age_s >= 0):
            raise ConfigError(f"max_command_age_s must be ≥ 0 (0 = off), got {self.max_command_age_s}")
        if self.ros_key is not None:
            try:
                if "*" in self.ros_key or "$" in self.ros_key:
                    raise zenoh.ZError("a key to publish on has no wildcards")
                zenoh.KeyExpr(self.ros_key)
            except zenoh.ZError as exc:
                raise ConfigError(f"ros_key: {self.ros_key!r} is not a Zenoh key to publish on ({exc})") from None


class Simulator(Service):
    name = "simulator"

    def __init__(self, config: SimConfig) -> None:
        super().__init__(config)
        self.cfg = config
        self.physics = Physics.load(config.model, config.free_floating)
        self.period = 1.0 / config.rate_hz
        if self.period < self.physics.timestep * (1 - 1e-9):
            raise ConfigError(f"rate_hz {config.rate_hz} is above the physics rate {1 / self.physics.timestep:g} Hz "
                              f"(model timestep {self.physics.timestep:g} s)")
        self.state_key = keys.joint_states(config.robot)
        self.command_key = keys.joint_commands(config.robot)
        self.announce = LayoutAnnouncer(every=max(1, round(config.names_every_s * config.rate_hz)))
        self.frame = 0
        self.pacer: Pacer | None = None
        self._ros_pub = None
        self._pub = None
        self._sub = None
        self._count_lock = threading.Lock()
        self.gate = CommandGate()
        self._awaiting: float | None = None  # lockstep: stamp of the published frame whose command is due
        self._deadline = self._repeat_at = 0.0
        self._started_at = 0.0
        self._last_timeout_log = float("-inf")
        self._waited_s = 0.0
        self._newest_stamp = float("-inf")  # sim time of the newest published frame (before any: every age passes)
        self._sending_stamp = float("inf")  # of the newest frame put or being put (none yet: no bound)
        self._recent: deque[tuple[float, float]] = deque()  # (wall, stamp) of frames published within the bound
        self._expired_stamp = float("-inf")  # newest stamp published more than the bound ago (wall time)

    @property
    def errors_key(self) -> str:
        return keys.errors(f"robot/{self.cfg.robot}")

    def start(self) -> None:
        # Fast mode is not bound to the wall clock, so back-pressure beats dropping frames;
        # real time must never stall the physics, so it drops under congestion (the default).
        unpaced = self.cfg.pace == "fast" or self.cfg.lockstep
        congestion = zenoh.CongestionControl.BLOCK if unpaced else zenoh.CongestionControl.DROP
        self._pub = self.session.declare_publisher(self.state_key, congestion_control=congestion,
                                                   encoding=JOINT_FRAME_ENCODING)
        self._sub = self.session.declare_subscriber(self.command_key, self._on_command)
        if self.cfg.ros_key:
            self._ros = ros2.JointStateCdr()
            self._ros_pub = self.session.declare_publisher(self.cfg.ros_key, congestion_control=congestion,
                                                           encoding=ros2.ZENOH_ENCODING)
        self.log.info("simulating %s: %d DOF, timestep %g s, publishing %s at %g Hz, pace %s%s",
                      self.cfg.robot, len(self.physics.dof_names), self.physics.timestep, self.state_key,
                      self.cfg.rate_hz, "lockstep" if self.cfg.lockstep else self.cfg.pace,
                      ", free-floating" if self.cfg.free_floating else "")
        self._wait_until = time.monotonic() + self.cfg.wait_subscriber_s

    # --------------------------------------------------------------- subscriber thread
    def _on_command(self, sample) -> None:
        """Decode and validate only; the physics thread applies the targets at its next step."""
        try:
            cmd = decode_joint_command(sample.payload.to_bytes())
        except NonFiniteError as exc:
            self.report_error("nan", str(exc), self.command_key)
            return
        except UnknownLayoutError as exc:
            self.report_error("unknown_layout", str(exc), self.command_key)
            return
        except CodecError as exc:
            # the codec checks the byte size against the joint count: that is a length error
            code = "wrong_length" if "should be" in str(exc) else exc.code
            self.report_error(code, str(exc), self.command_key)
            return
        except Exception as exc:  # a bug here must not kill the subscriber or the service
            self.log.exception("unexpected error decoding a joint command")
            self.report_error("internal", f"{type(exc).__name__}: {exc}", self.command_key)
            return
        try:
            targets = self.physics.validate(cmd)  # a bad command is reported as such, whatever its age
            age = self.command_age_s(float(cmd.stamp))
            if age is not None:
                self.report_error("stale", f"command seq {cmd.seq} stamped at sim time {float(cmd.stamp):.3f} s is "
                                  f"{age:.3f} s older than the newest frame ({self._newest_stamp:.3f} s), over "
                                  f"--max-command-age-s {self.cfg.max_command_age_s:g}: delayed or replayed",
                                  self.command_key)
                return
            self.physics.set_targets(targets)
            with self._count_lock:
                self.counters["commands"] += 1
        except CommandError as exc:
            self.report_error(exc.code, exc.detail, self.command_key)
        except Exception as exc:
            self.log.exception("unexpected error handling a joint command")
            self.report_error("internal", f"{type(exc).__name__}: {exc}", self.command_key)
        finally:  # after the targets are stashed; a rejected command still answers its tick (no stall),
            # and no tick not sent yet: one stamp from the future (a controller still on the clock of a
            # previous run, or forged) would otherwise release lockstep's every wait up to it
            self.gate.arrived(min(float(cmd.stamp), self._sending_stamp))

    def command_age_s(self, stamp: float) -> float | None:
        """How much sim time a command stamped ``stamp`` is behind the newest published frame, if
        it is stale (over the bound in sim time, and its frame published over the bound ago in wall
        time); None if it may be applied."""
        bound = self.cfg.max_command_age_s
        age = self._newest_stamp - stamp
        return age if bound > 0 and age > bound and stamp <= self._expired_stamp + 1e-9 else None

    def note_published(self, stamp: float, wall: float) -> None:
        """Keep the (wall, stamp) of the frames published within the bound (physics thread only)."""
        self._newest_stamp = stamp
        if self.cfg.max_command_age_s <= 0:
            return
        recent = self._recent
        recent.append((wall, stamp))
        while recent and (recent[0][0] < wall - self.cfg.max_command_age_s or len(recent) > MAX_RECENT_FRAMES):
            self._expired_stamp = recent.popleft()[1]

    # --------------------------------------------------------------- main thread
    def step(self) -> float:
        if self.pacer is None:  # not started: sim time 0 begins when someone listens (or on timeout)
            if not self._pub.matching_status.matching and time.monotonic() < self._wait_until:
                return 0.02
            self.pacer = Pacer()
            self._started_at = time.monotonic()
            self.log.info("sim time starts (%s)", "subscriber matched" if self._pub.matching_status.matching
                          else "no subscriber yet")
        if self._awaiting is not None:
            return self._await_command()
        t = self.frame * self.period
        if self.cfg.duration_s and t > self.cfg.duration_s + 1e-9:
            self.stop()
            return 0.0
        if self.cfg.pace == "realtime" and not self.cfg.lockstep:
            wait = self.pacer.wait_s(t)
            if wait > 0:
                return wait
        self.physics.step_until(t)
        if not self.physics.is_finite():  # never publish garbage; this would be a model bug
            self.report_error("unstable", f"physics diverged at sim time {self.physics.time:.3f} s", self.state_key)
            self.stop()
            return 0.0
        self._publish()
        if self.cfg.lockstep:
            now = time.monotonic()
            self._awaiting = t
            first = self.frame == 0
            self._deadline = now + (max(self.cfg.wait_subscriber_s, self.cfg.lockstep_timeout_s) if first
                                    else self.cfg.lockstep_timeout_s)
            self._repeat_at = now + FRAME0_REPEAT_S
        else:
            self.frame += 1
        self._update_gauges()
        return 0.0

    def _await_command(self) -> float:
        """Lockstep: step on once the command for the published frame is in (or on timeout)."""
        t0 = time.monotonic()
        arrived = self.gate.wait(self._awaiting, LOCKSTEP_POLL_S)
        now = time.monotonic()
        self._waited_s += now - t0
        if arrived:
            self._awaiting = None
            self.frame += 1
            return 0.0
        if now >= self._deadline:
            self.counters["lockstep_timeouts"] += 1
            if now - self._last_timeout_log >= 1.0:
                self._last_timeout_log = now
                self.log.warning("lockstep: no command for sim time %.3f s after %.2f s; stepping on (%d timeouts)",
                                 self._awaiting, self.cfg.lockstep_timeout_s, self.counters["lockstep_timeouts"])
            self._awaiting = None
            self.frame += 1
        elif self.frame == 0 and now >= self._repeat_at:  # nobody answered yet: frame 0 again for a late controller
            self._publish()
            self._repeat_at = now + FRAME0_REPEAT_S
        return 0.0

    def _update_gauges(self) -> None:
        t = self.physics.time
        wall = time.monotonic() - self._started_at
        self.gauges.update(sim_time=t, lag_s=self.pacer.lag_s, drift_s=self.pacer.drift_s(t),
                           speed=t / wall if wall > 0 else 0.0)
        if self.cfg.lockstep:  # wall time spent waiting for the controller, per frame
            self.gauges["lockstep_wait_ms"] = 1e3 * self._waited_s / max(self.frame, 1)
        self.counters["rebases"] = self.pacer.rebases

    def _publish(self) -> None:
        positions, velocities = self.physics.state()
        state = JointState(self.physics.dof_names, positions, velocities if self.cfg.velocities else None,
                           stamp=self.physics.time, seq=self.frame, stream=self.cfg.robot)
        self._sending_stamp = float(state.stamp)  # before the put: its answer may come before the put returns
        self._pub.put(encode_joint_state(state, names_inline=self.announce(ares.LAYOUT_ID)))
        self.note_published(float(state.stamp), time.monotonic())  # after the put: a command answers a frame sent
        if self._ros_pub is not None:
            self._ros_pub.put(self._ros.encode(state.stamp, state.names, state.positions, state.velocities))
        self.counters["published"] += 1

    def shutdown(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
        if self._pub is not None:
            self._pub.undeclare()
        if self._ros_pub is not None:
            self._ros_pub.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(SimConfig, argv, prog="ares sim")
    try:
        sim = Simulator(cfg)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"ares sim: error: {exc}", file=sys.stderr)
        return 2
    return sim.run()
