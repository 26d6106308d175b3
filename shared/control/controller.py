"""The controller of Fig. 3 as one pure object: director + defensive posture + one module per
primitive + motor controller, driven by the simulator's clock. The service only wires it to Zenoh.

Every joint_states frame is one control tick: :meth:`Controller.tick` returns the merged joint
command for that stamp and the events it caused. :meth:`Controller.submit` handles a perform
request; if the robot is idle in the guard the movement starts at once (at the latest sim stamp)
and the first command is returned with the reply, so it can go out without waiting for a tick.
Thread-safe: the query and the subscriber callbacks may call in from different threads.

Time is checked, not trusted: a stamp that does not continue the sim clock is rejected unless a
run of frames confirms it (:class:`~shared.control.clock.ClockGuard`). When the ticks stop for
``tick_timeout_s`` of wall time (the simulator died or is cut off), :meth:`Controller.watchdog`
ends the running movement with an ``aborted`` event and every queued request with ``expired``,
and new requests are refused (``not_ready``) until ticks come back: nothing runs late after an
outage. Requests that arrive before the first tick wait at most ``max_wait_s``.

Usage::

    ctl = Controller(modules, DefensivePosture(guard, 0.05, mask), n_dofs=132)
    out = ctl.tick(stamp, measured_q)      # out.command (132,) or None, out.events
    res = ctl.submit(payload_bytes)        # res.reply, res.events, res.command
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from shared.control.arbitration import MotorController
from shared.control.clock import ClockGuard
from shared.control.director import Director, Pending
from shared.control.playback import Movement
from shared.control.posture import DefensivePosture
from shared.control.primitive_module import PrimitiveModule
from shared.messages import ControllerEvent, PerformReply

DEFENSIVE_PRIORITY = 0
FEEDFORWARD_STEP_S = 0.002
TICK_TIMEOUT_S = 0.5  # no joint_states for this long (wall time): the sim clock has stopped
MAX_WAIT_S = 3.0  # a request accepted before the first tick expires if none comes within this


@dataclass
class TickOutput:
    command: np.ndarray | None
    events: list[ControllerEvent] = field(default_factory=list)
    stamp: float = 0.0
    rejected: str | None = None  # why the frame's stamp was not believed (nothing was done)


@dataclass
class SubmitOutput:
    reply: PerformReply
    events: list[ControllerEvent] = field(default_factory=list)
    command: np.ndarray | None = None
    stamp: float | None = None


class Controller:
    def __init__(self, modules: Mapping[str, PrimitiveModule], defensive: DefensivePosture, n_dofs: int, *,
                 posture_name: str = "guard", max_queue: int = 8, limits: np.ndarray | None = None,
                 feedforward: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
                 clock: ClockGuard | None = None, tick_timeout_s: float = TICK_TIMEOUT_S,
                 max_wait_s: float = MAX_WAIT_S) -> None:
        """``limits`` (n, 2): every command is clipped into them. ``feedforward(q, q̇, q̈) -> u``
        (e.g. :class:`~shared.control.feedforward.InverseDynamicsFeedforward`) turns the planned
        motion into servo targets that track it (see :meth:`_feedforward`). ``clock`` decides which
        stamps are believed; ``tick_timeout_s`` and ``max_wait_s`` (wall s) see the module docstring."""
        self.director = Director(modules, max_queue=max_queue)
        self.clock = clock or ClockGuard()
        self.tick_timeout_s = tick_timeout_s
        self.max_wait_s = max_wait_s
        self.last_tick_wall: float | None = None  # monotonic time of the last believed tick
        self.outage = False  # ticks had come and then stopped for tick_timeout_s
        self.defensive = defensive
        self.posture_name = posture_name
        self.motor = MotorController(n_dofs)
        self.n_dofs = n_dofs
        self.active: Movement | None = None
        self.last_stamp: float | None = None
        self.last_measured: np.ndarray | None = None
        self.limits = None if limits is None else np.asarray(limits, dtype=np.float64)
        if self.limits is not None and self.limits.shape != (n_dofs, 2):
            raise ValueError(f"limits must have shape ({n_dofs}, 2), got {self.limits.shape}")
        self.feedforward = feedforward
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ requests
    def submit(self, payload: bytes | str | None, now: float | None = None) -> SubmitOutput:
        """Handle one perform request (``now``: monotonic wall time, for the outage rules)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._watch(now)
            not_ready = None
            if self.outage:
                not_ready = (f"no joint_states for {now - self.last_tick_wall:.1f} s (the simulator is stopped or "
                             "unreachable): nothing can run until its clock comes back")
            reply, pending = self.director.submit(payload, self.last_stamp, self.active.id if self.active else None,
                                                  not_ready=not_ready)
            if pending is None:
                event = ControllerEvent(kind="rejected", id=reply.id, primitive=reply.primitive,
                                        sim_time=self.last_stamp or 0.0, code=reply.code, detail=reply.reason or "")
                return SubmitOutput(reply, [event])
            if self.last_tick_wall is None:  # no clock yet: it must come soon, or the request expires
                pending.deadline = now + self.max_wait_s
            events = [self._event("accepted", pending)]
            out = SubmitOutput(reply, events)
            if self.active is None and self.last_stamp is not None:
                started = self._maybe_start(self.last_stamp)
                if started is not None:
                    events.append(started)
                    out.command = self._merge(self.last_stamp)
                    out.stamp = self.last_stamp
            return out

    # ------------------------------------------------------------------ control tick
    def tick(self, stamp: float, measured: np.ndarray, now: float | None = None) -> TickOutput:
        """One control tick at sim time ``stamp`` (``now``: monotonic wall time of its arrival)."""
        measured = np.asarray(measured, dtype=np.float64)
        if measured.shape != (self.n_dofs,):
            raise ValueError(f"measured state has shape {measured.shape}, expected ({self.n_dofs},)")
        now = time.monotonic() if now is None else now
        with self._lock:
            events: list[ControllerEvent] = self._watch(now)  # an outage this frame ends, if unnoticed
            if self.outage:  # the clock is back after an outage: start over from wherever the robot is
                self.clock.restart()
                self.last_stamp, self.motor.last, self.outage = None, None, False
            verdict = self.clock.check(float(stamp))
            if verdict == "rejected":
                return TickOutput(None, [], float(stamp), rejected=self.clock.reason)
            if self.last_tick_wall is None:  # the clock runs: what waited for it waits its turn now
                for p in self.director.queue:
                    p.deadline = None
            self.last_tick_wall = now
            if verdict == "reset" and self.last_stamp is not None:
                # The simulator was reset (or its clock jumped): what was playing no longer matches the robot.
                if self.active is not None:
                    how = "went back" if stamp < self.last_stamp else "jumped ahead"
                    events.append(self._movement_event("preempted", self.active, stamp,
                                                       detail=f"sim clock {how} from {self.last_stamp:.4f} s"))
                    self.active = None
                self.motor.last = None
                self.defensive.engage(stamp, measured)
            elif self.last_stamp is None:
                self.defensive.engage(stamp, measured)  # start-up: from wherever the robot is
            self.last_stamp = float(stamp)
            self.last_measured = measured.copy()

            finishing = None
            if self.active is not None and self.active.is_finished(stamp):
                finishing, self.active = self.active, None
                events.append(self._movement_event("finished", finishing, stamp))
            if self.active is None and not self.defensive.engaged:
                current = self.motor.last if self.motor.last is not None else measured
                if finishing is not None:
                    current = current.copy()
                    current[finishing.index] = finishing.positions(stamp)
                self.defensive.engage(stamp, current)
            if self.active is None:
                was = self.defensive.achieved
                if self.defensive.observe(stamp, measured):
                    kind = "posture_achieved" if self.defensive.achieved else "posture_lost"
                    if was or self.defensive.achieved:
                        events.append(ControllerEvent(kind=kind, primitive=self.posture_name, sim_time=stamp,
                                                      detail=f"max error {self.defensive.last_error_rad:.4f} rad, "
                                                      f"tolerance {self.defensive.tolerance_rad} rad"))
                started = self._maybe_start(stamp)
                if started is not None:
                    events.append(started)
            command = self._merge(stamp, finishing)
            return TickOutput(command, events, float(stamp))

    def watchdog(self, now: float | None = None) -> list[ControllerEvent]:
        """Call a few times a second: the events of an outage beginning (ticks stopped for
        ``tick_timeout_s``) and of requests that waited too long for the first tick."""
        now = time.monotonic() if now is None else now
        with self._lock:
            return self._watch(now)

    def _watch(self, now: float) -> list[ControllerEvent]:
        events = self._expire_waiting(now)
        if self.outage or self.last_tick_wall is None or now - self.last_tick_wall < self.tick_timeout_s:
            return events
        self.outage = True
        silent = now - self.last_tick_wall
        t = self.last_stamp or 0.0
        if self.active is not None:
            events.append(self._movement_event(
                "aborted", self.active, t, detail=f"no joint_states for {silent:.2f} s (simulator stopped or "
                f"unreachable): the movement cannot be finished; {self.active.end_time - t:.3f} s of it were left"))
            self.active = None
        for p in self.director.drain():
            events.append(self._event("expired", p, t, detail=f"no joint_states for {silent:.2f} s: the request "
                                      "would run late, so it is dropped; send it again when the robot is back"))
        return events

    def _expire_waiting(self, now: float) -> list[ControllerEvent]:
        return [self._event("expired", p, detail=f"no joint_states within {self.max_wait_s:g} s of the request: "
                            "the robot's clock has not started; send it again when it runs")
                for p in self.director.expire(now)]

    def journal(self) -> dict:
        """What is in flight, for a successor to end explicitly if this process dies (see the service)."""
        with self._lock:
            active = None if self.active is None else {"id": self.active.id, "primitive": self.active.primitive,
                                                        "start_time": self.active.start_time,
                                                        "duration_s": self.active.duration_s}
            queued = [{"id": p.id, "primitive": p.module.name} for p in self.director.queue]
            return {"active": active, "queued": queued, "sim_time": self.last_stamp}

    def stop(self) -> list[ControllerEvent]:
        """Controller shutting down: the active movement and queued requests are preempted."""
        with self._lock:
            t = self.last_stamp or 0.0
            events = []
            if self.active is not None:
                events.append(self._movement_event("preempted", self.active, t, detail="controller stopping"))
                self.active = None
            for p in self.director.drain():
                events.append(self._event("preempted", p, t, detail="controller stopping before it started"))
            return events

    @property
    def queue_length(self) -> int:
        return len(self.director.queue)

    # ------------------------------------------------------------------ internals
    def _maybe_start(self, stamp: float) -> ControllerEvent | None:
        pending = self.director.next_ready(self.posture_name, self.defensive.achieved, self.defensive.held_s(stamp))
        if pending is None:
            return None
        self.active = pending.module.activate(pending.plan, stamp, pending.id)
        self.defensive.disengage()
        return self._movement_event("started", self.active, stamp)

    def _merge(self, stamp: float, finishing: Movement | None = None) -> np.ndarray | None:
        command = self._nominal(stamp, finishing, commit=True)
        if command is None:
            return None
        if self.feedforward is not None:
            command = self._feedforward(stamp, finishing, command)
        if self.limits is not None:
            command = np.clip(command, self.limits[:, 0], self.limits[:, 1])
        return command

    def _nominal(self, t: float, finishing: Movement | None, commit: bool) -> np.ndarray | None:
        """The motor controller's arbitration of every module's command at sim time t."""
        self.motor.offer("defensive_posture", DEFENSIVE_PRIORITY, self.defensive.command(t))
        for mv in (finishing, self.active):
            if mv is not None:  # a finishing movement sends its final pose on its last tick
                module = self.director.modules[mv.primitive]
                self.motor.offer(mv.primitive, module.priority, mv.positions(t), mv.index)
        command, _ = self.motor.resolve(commit=commit)
        return command

    def _feedforward(self, t: float, finishing: Movement | None, q: np.ndarray) -> np.ndarray:
        """Servo targets that track the plan: derivatives of the arbitrated command by central
        differences (h = 2 ms; plans are smooth min-jerk curves), then ``self.feedforward``."""
        h = FEEDFORWARD_STEP_S
        q_minus = self._nominal(t - h, finishing, commit=False)
        q_plus = self._nominal(t + h, finishing, commit=False)
        velocity = (q_plus - q_minus) / (2 * h)
        acceleration = (q_plus - 2 * q + q_minus) / (h * h)
        return self.feedforward(q, velocity, acceleration)

    def _event(self, kind: str, p: Pending, sim_time: float | None = None, detail: str = "") -> ControllerEvent:
        return ControllerEvent(kind=kind, id=p.id, primitive=p.module.name,
                               sim_time=(self.last_stamp or 0.0) if sim_time is None else sim_time,
                               duration_s=p.plan.duration_s, params=[float(x) for x in p.plan.params],
                               target=None if p.plan.target is None else [float(x) for x in p.plan.target],
                               detail=detail)

    def _movement_event(self, kind: str, mv: Movement, stamp: float, detail: str = "") -> ControllerEvent:
        if kind == "finished" and not detail:
            detail = f"ran {stamp - mv.start_time:.4f} s of {mv.duration_s:.4f} s requested"
        return ControllerEvent(kind=kind, id=mv.id, primitive=mv.primitive, sim_time=float(stamp),
                               duration_s=mv.duration_s, start_time=mv.start_time, params=mv.params,
                               target=mv.target, detail=detail)
