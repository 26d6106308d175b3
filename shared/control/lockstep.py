"""The simulator and the controller in one process, stepped in lockstep (physics on, no bus).

Each tick does what the two services do over Zenoh: physics steps to the tick's sim time, the
joint state is read, the controller ticks on it, its command becomes the servo targets for the
following steps (so a command acts one tick after the state it answers, as on the bus when the
command arrives before the next physics step). Deterministic and several times faster than real
time; for tests and benchmarks that need the robot's physical movements without processes.

Usage::

    robot = LockstepRobot(build_controller(ControllerConfig()))   # services.controller.main's composition
    robot.run_until_idle()                             # from the T-pose to the guard
    reply = robot.submit(PerformRequest(primitive="jab", target=[0.56, 0.15, 1.47]))
    robot.run_until_idle()
    robot.times, robot.frames, robot.events            # (T,), (T, 132), ControllerEvents
"""

from __future__ import annotations

import numpy as np

from shared.codec import encode_message
from shared.control.controller import Controller
from shared.messages import ControllerEvent, PerformReply, PerformRequest
from shared.physics import Physics, TargetUpdate


class LockstepRobot:
    def __init__(self, controller: Controller, physics: Physics | None = None, rate_hz: float = 100.0) -> None:
        self.controller = controller
        self.physics = physics if physics is not None else Physics.load()
        self.period = 1.0 / rate_hz
        self._all = np.arange(len(self.physics.dof_names))
        self._tick = 0
        self._times: list[float] = []
        self._frames: list[np.ndarray] = []
        self.events: list[ControllerEvent] = []

    @property
    def time(self) -> float:
        return self._tick * self.period

    @property
    def times(self) -> np.ndarray:
        return np.array(self._times)

    @property
    def frames(self) -> np.ndarray:
        return np.array(self._frames)

    def _apply(self, command: np.ndarray | None) -> None:
        if command is not None:
            self.physics.set_targets(TargetUpdate(self._all, command))

    def tick(self) -> None:
        t = self._tick * self.period
        self.physics.step_until(t)
        q, _ = self.physics.state()
        self._times.append(t)
        self._frames.append(q)
        out = self.controller.tick(t, q)
        self.events.extend(out.events)
        self._apply(out.command)
        self._tick += 1

    def submit(self, request: PerformRequest) -> PerformReply:
        out = self.controller.submit(encode_message(request))
        self.events.extend(out.events)
        self._apply(out.command)
        return out.reply

    def idle(self) -> bool:
        """Nothing running or queued and the guard held."""
        c = self.controller
        return c.active is None and c.queue_length == 0 and c.defensive.achieved

    def run_until_idle(self, max_s: float = 30.0) -> None:
        end = self.time + max_s
        self.tick()
        while not self.idle():
            if self.time > end:
                raise TimeoutError(f"the robot is not idle after {max_s} s of sim time")
            self.tick()

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.period))):
            self.tick()

    def event(self, kind: str, rid: str) -> ControllerEvent | None:
        return next((e for e in self.events if e.kind == kind and e.id == rid), None)
