"""``ares controller``: the behavior-based controller of §IV on the bus (thin wiring around
:class:`shared.control.controller.Controller`).

* queryable ``robot/{robot}/perform``: PerformRequest → PerformReply (accepted + id, or rejected
  with a code and reason); the *director* queues accepted requests;
* subscribes ``robot/{robot}/joint_states``: every frame is one control tick on the sim clock;
* publishes ``robot/{robot}/joint_commands`` (all 132 DOF, stamp = the tick's sim time, source =
  the running movement's id or ``guard``) once per tick, i.e. at the simulator's publish rate;
* publishes ``robot/{robot}/events``: accepted, started, finished, rejected, preempted,
  posture_achieved, posture_lost (ControllerEvent JSON, with ids and sim times);
* bad requests and frames are reported on ``service/controller/{instance}/errors``; a stamp that
  does not continue the sim clock is not believed (``clock_jump``) unless frames confirm it;
* when joint_states stop for ``--tick-timeout-s`` the running movement ends with ``aborted`` and
  queued requests with ``expired``; requests are then refused (``not_ready``) until ticks resume;
* with ``--journal FILE`` (``ares up`` gives one) it records what is in flight, so that after a crash
  its successor ends those movements explicitly (``aborted`` / ``expired``, "controller restarted").

Run: ``ares controller --connect tcp/127.0.0.1:7447 [--robot ares] [--max-queue 8]``
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from shared import ares, keys, limits
from shared.codec import (JOINT_FRAME_ENCODING, CodecError, JointCommand, LayoutAnnouncer, decode_joint_state,
                          encode_joint_command, encode_message, json_encoding)
from shared.config import ConfigError, ServiceConfig, load_config
from shared.control.clock import ClockGuard
from shared.control.controller import Controller
from shared.control.feedforward import InverseDynamicsFeedforward
from shared.control.posture import DefensivePosture, Posture, PostureFileError
from shared.control.primitive_module import PlanSettings, PrimitiveModule
from shared.messages import END_KINDS, ControllerEvent, PerformReply, PerformRequest
from shared.primitive import PRIMITIVES_DIR, Primitive, PrimitiveFileError
from shared.service import Service

# The five of §IV and the robot's punch (models/primitives/punch.json, derived from the human-fitted
# one): the imitator answers a human's punch with it (docs/prediction.md).
DEFAULT_PRIMITIVES = [*ares.PRIMITIVES, "punch"]
#: Events after which the journal is rewritten (what is in flight changed).
JOURNALED = ("accepted", "started", *END_KINDS)
#: A restarted controller's events for what its predecessor left go out once a subscriber of the
#: events is known (at most this long after start) and a moment later: a put right after the
#: session opens reaches nobody, and the waiting `ares perform --wait` would never hear the end.
RECOVERY_LISTEN_S, RECOVERY_SETTLE_S = 3.0, 0.3


@dataclass
class ControllerConfig(ServiceConfig):
    """Run the behavior-based controller that performs primitives on command (paper §IV).

    Answers `ares perform` requests on robot/{robot}/perform, holds the guard posture between
    movements, and drives the simulator through robot/{robot}/joint_commands, one command per
    joint_states frame it hears. Its events (accepted, started, finished, rejected, ...) go to
    robot/{robot}/events.

    examples:
      ares controller
      ares controller --primitives jab hook --max-queue 4
    """

    primitives_dir: str = field(default=str(PRIMITIVES_DIR), metadata={"help": "directory of the primitive files"})
    primitives: list[str] = field(default_factory=lambda: list(DEFAULT_PRIMITIVES),
                                  metadata={"help": "primitives to load (one module each)"})
    posture: str = field(default="guard", metadata={"help": "defensive posture file name in primitives_dir (no .json)"})
    max_queue: int = field(default=8, metadata={"help": "requests that may wait behind the running one"})
    min_duration_s: float = field(default=0.1, metadata={"help": "shortest duration a request may ask for"})
    max_duration_s: float = field(default=5.0, metadata={"help": "longest duration a request may ask for"})
    feedforward: bool = field(default=True, metadata={
        "help": "servo targets from inverse dynamics of the plan (u = q + (τ + kv q̇)/kp) so joints track it"})
    lookahead_s: float = field(default=0.0, metadata={
        "help": "sample movements this far ahead of the tick's sim time (a cruder lag compensation)"})
    return_speed_rad_s: float = field(default=3.0, metadata={"help": "peak joint speed of the return to the guard"})
    min_return_s: float = field(default=0.4, metadata={"help": "shortest return to the guard"})
    tick_timeout_s: float = field(default=0.5, metadata={
        "help": "no joint_states for this long (wall s): abort the movement, expire the queue, refuse requests"})
    max_wait_s: float = field(default=3.0, metadata={
        "help": "a request accepted before the first tick expires if no tick comes within this (wall s)"})
    max_clock_step_s: float = field(default=0.5, metadata={
        "help": "largest step of the sim clock between two ticks believed without confirmation"})
    clock_confirm_frames: int = field(default=10, metadata={
        "help": "frames in a row that must continue a jumped sim clock before it is believed (a reset)"})
    journal: str | None = field(default=None, metadata={
        "help": "file recording the movements in flight, so a restarted controller can end them explicitly"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_queue < 1:
            raise ConfigError("max_queue must be ≥ 1")
        if not (0 < self.min_duration_s <= self.max_duration_s):
            raise ConfigError("need 0 < min_duration_s ≤ max_duration_s")
        if not (0 <= self.lookahead_s < 0.5):
            raise ConfigError("lookahead_s must be in [0, 0.5)")
        if not (self.return_speed_rad_s > 0 and self.min_return_s >= 0):
            raise ConfigError("return_speed_rad_s must be > 0 and min_return_s ≥ 0")
        if not self.primitives:
            raise ConfigError("load at least one primitive")
        if not (self.tick_timeout_s > 0 and self.max_wait_s > 0 and self.max_clock_step_s > 0):
            raise ConfigError("tick_timeout_s, max_wait_s and max_clock_step_s must be > 0")
        if self.clock_confirm_frames < 1:
            raise ConfigError("clock_confirm_frames must be ≥ 1")


def build_controller(cfg: ControllerConfig) -> Controller:
    """Load the posture and primitive files and compose the controller (raises on bad files)."""
    from shared.robot import Robot  # MuJoCo model for IK refinement

    directory = Path(cfg.primitives_dir)
    guard = Posture.load(directory / f"{cfg.posture}.json")
    q_guard = guard.vector(ares.DOF_NAMES)
    robot = Robot.load()
    settings = PlanSettings(min_duration_s=cfg.min_duration_s, max_duration_s=cfg.max_duration_s,
                            lookahead_s=cfg.lookahead_s)
    modules = {}
    for name in cfg.primitives:
        primitive = Primitive.load(directory / f"{name}.json")
        modules[primitive.name] = PrimitiveModule(primitive, q_guard, ares.DOF_NAMES, robot=robot, settings=settings)
    for module in modules.values():  # warm up (numba loads, MuJoCo buffers) so the first request is fast
        module.plan(PerformRequest(primitive=module.name, target=None))
        if module.primitive.effector is not None:
            module.plan(PerformRequest(primitive=module.name, target=module.ranges.mean(axis=1).tolist()))
    defensive = DefensivePosture(q_guard, guard.tolerance_rad, guard.mask(ares.DOF_NAMES),
                                 max_speed_rad_s=cfg.return_speed_rad_s, min_return_s=cfg.min_return_s)
    return Controller(modules, defensive, ares.DOF_COUNT, posture_name=guard.name, max_queue=cfg.max_queue,
                      limits=robot.limits, feedforward=InverseDynamicsFeedforward(robot) if cfg.feedforward else None,
                      clock=ClockGuard(cfg.max_clock_step_s, cfg.clock_confirm_frames),
                      tick_timeout_s=cfg.tick_timeout_s, max_wait_s=cfg.max_wait_s)


class ControllerService(Service):
    name = "controller"

    def __init__(self, config: ControllerConfig, controller: Controller) -> None:
        super().__init__(config)
        self.cfg = config
        self.controller = controller
        self.perform_key = keys.perform(config.robot)
        self.state_key = keys.joint_states(config.robot)
        self.command_key = keys.joint_commands(config.robot)
        self.events_key = keys.events(config.robot)
        self.announce = LayoutAnnouncer(every=100)
        self._out_lock = threading.Lock()  # keeps commands and events in tick order across threads
        self._seq = 0
        self._measured = np.zeros(ares.DOF_COUNT)
        self._have_full_state = False
        self._cmd_pub = self._event_pub = self._sub = self._queryable = None

    def start(self) -> None:
        self._cmd_pub = self.session.declare_publisher(self.command_key, encoding=JOINT_FRAME_ENCODING)
        self._event_pub = self.session.declare_publisher(self.events_key, encoding=json_encoding(ControllerEvent))
        self._sub = self.session.declare_subscriber(self.state_key, self._on_state)
        self._queryable = self.session.declare_queryable(self.perform_key, self._on_perform)
        self._end_predecessors()
        self.log.info("serving %s with %s; ticking on %s", self.perform_key,
                      ", ".join(sorted(self.controller.director.modules)), self.state_key)

    # --------------------------------------------------------------- callbacks
    def _on_state(self, sample) -> None:
        if self.stop_event.is_set():
            return  # stopping: drop any backlog (a fast simulator can queue thousands of frames)
        try:
            self._tick(sample)
        except Exception as exc:  # a bug must cost one frame, never the subscriber
            self.log.exception("internal error handling a joint_states frame")
            self.report_error("internal", f"{type(exc).__name__}: {exc}", self.state_key)

    def _tick(self, sample) -> None:
        try:
            state = decode_joint_state(sample.payload.to_bytes())  # seq, stamp and names within shared.limits
        except CodecError as exc:
            self.report_error(exc.code, str(exc), self.state_key)
            return
        if state.names == ares.DOF_NAMES:
            measured, full = np.array(state.positions), True
        else:  # a subset: merge by name, unknown names are an error
            index = {n: i for i, n in enumerate(ares.DOF_NAMES)}
            unknown = [n for n in state.names if n not in index]
            if unknown:
                self.report_error("unknown_joint", f"joint_states names unknown DOFs {unknown[:5]}", self.state_key)
                return
            measured, full = self._measured.copy(), self._have_full_state
            measured[[index[n] for n in state.names]] = state.positions
        if not full:
            self._measured = measured
            return  # not safe to plan from a partly known posture
        with self._out_lock:
            out = self.controller.tick(float(state.stamp), measured)
            if out.rejected is not None:  # nothing of this frame is kept, its positions neither
                self.report_error("clock_jump", out.rejected, self.state_key)
                return
            self._measured, self._have_full_state = measured, True
            if out.command is not None:
                self._send_command(out.command, out.stamp)
            self._send_events(out.events)
        self.counters["ticks"] += 1

    def _on_perform(self, query) -> None:
        if self.stop_event.is_set():
            return
        try:
            self._perform(query)
        except Exception as exc:  # a bug must cost one request (with a reply), never the queryable
            self.log.exception("internal error handling a perform request")
            self.report_error("internal", f"{type(exc).__name__}: {exc}", self.perform_key)

    def _perform(self, query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else None
        with self._out_lock:
            out = self.controller.submit(payload)
            if out.command is not None:  # started at once: the first command goes out now
                self._send_command(out.command, out.stamp)
            query.reply(self.perform_key, encode_message(out.reply), encoding=json_encoding(PerformReply))
            self._send_events(out.events)
        if out.reply.accepted:
            self.counters["accepted"] += 1
        else:
            self.counters[f"rejected.{out.reply.code}"] += 1
            self.report_error(out.reply.code or "rejected", out.reply.reason or "", self.perform_key)

    # --------------------------------------------------------------- output
    def _send_command(self, q: np.ndarray, stamp: float | None) -> None:
        active = self.controller.active
        cmd = JointCommand(ares.DOF_NAMES, q, stamp=float(stamp or 0.0), seq=self._seq, stream=self.cfg.robot,
                           source=active.id if active is not None else "guard")
        try:
            self._cmd_pub.put(encode_joint_command(cmd, names_inline=self.announce(ares.LAYOUT_ID)))
        except zenoh.ZError:  # the session is closing under us (SIGTERM with a backlog)
            return
        self._seq += 1

    def _send_events(self, events, journal: bool = True) -> None:
        # the journal first: once anyone has heard "started", a successor knows what to end
        if journal and any(e.kind in JOURNALED for e in events):
            self._write_journal()
        for event in events:
            self._event_pub.put(encode_message(event))
            self.counters[f"events.{event.kind}"] += 1
            if event.kind in ("started", *END_KINDS):
                self.log.info("%s %s %s at sim %.3f s %s", event.kind, event.primitive, event.id, event.sim_time,
                              event.detail)

    # --------------------------------------------------------------- journal (supervised restarts)
    def _write_journal(self) -> None:
        """What is in flight, atomically (write + rename), so a successor can end it if we die."""
        if not self.cfg.journal:
            return
        path = Path(self.cfg.journal)
        entry = {"instance": self.instance, "pid": os.getpid(), **self.controller.journal()}
        tmp = path.with_name(path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(entry))
            os.replace(tmp, path)
        except OSError as exc:
            self.report_error("journal", f"cannot write {path}: {exc}", "")

    def _end_predecessors(self) -> None:
        """End, with explicit events, what a previous controller (crashed, restarted) left in flight."""
        if not self.cfg.journal:
            return
        path = Path(self.cfg.journal)
        try:
            entry = json.loads(path.read_text())
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            self.log.warning("journal %s unreadable (%s): ignored", path, exc)
            entry = {}
        events = []
        try:
            t = limits.check_time(entry.get("sim_time") or 0.0, "journal sim_time")
            who = f"controller restarted: pid {int(entry.get('pid', 0))} stopped"
            active = entry.get("active")
            if active:
                events.append(ControllerEvent(kind="aborted", id=str(active["id"]), primitive=str(active["primitive"]),
                                              sim_time=t, start_time=limits.check_time(active["start_time"]),
                                              duration_s=limits.check_time(active["duration_s"]),
                                              detail=f"{who} during the movement; it cannot be finished"))
            for q in entry.get("queued", []):
                events.append(ControllerEvent(kind="expired", id=str(q["id"]), primitive=str(q["primitive"]),
                                              sim_time=t, detail=f"{who} before it started; send it again"))
        except (KeyError, TypeError, ValueError) as exc:
            self.log.warning("journal %s malformed (%s): ignored", path, exc)
            events = []
        if events:
            self._await_event_subscribers()
        with self._out_lock:  # the predecessor's entries stay in the journal until these are out
            self._send_events(events, journal=False)
        self._write_journal()

    def _await_event_subscribers(self) -> None:
        deadline = time.monotonic() + RECOVERY_LISTEN_S
        while not self._event_pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        # subscribers are learned peer by peer: the first known does not mean every one is
        time.sleep(RECOVERY_SETTLE_S)

    def step(self) -> float:
        events = self.controller.watchdog()
        if events:
            with self._out_lock:
                self._send_events(events)
        self.gauges.update(queue=float(self.controller.queue_length),
                           posture_error_rad=float(min(self.controller.defensive.last_error_rad, 1e9)),
                           sim_time=float(self.controller.last_stamp or 0.0))
        return 0.1

    def shutdown(self) -> None:
        if self._queryable is not None:
            self._queryable.undeclare()
        if self._sub is not None:
            self._sub.undeclare()
        with self._out_lock:
            self._send_events(self.controller.stop())
        self._write_journal()


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(ControllerConfig, argv, prog="ares controller")
    try:
        controller = build_controller(cfg)
    except (PrimitiveFileError, PostureFileError, ValueError, OSError) as exc:
        print(f"ares controller: error: {exc}")
        return 2
    return ControllerService(cfg, controller).run()
