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
    LockstepRobot(controller, command_delay=stall_delays(10.0, 4, seed=0))   # the controller stalling
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from shared.codec import encode_message
from shared.control.controller import Controller
from shared.messages import ControllerEvent, PerformReply, PerformRequest
from shared.physics import Physics, TargetUpdate


def stall_delays(rate_hz: float, max_ticks: int, seed: int, period_s: float = 0.01) -> Callable[[int], int]:
    """Seeded controller stalls: at each tick one begins with probability ``rate_hz`` × period and
    lasts 1…``max_ticks`` ticks (uniform); the commands of a stall's ticks all arrive when it ends."""
    if not (rate_hz >= 0 and rate_hz * period_s <= 1 and max_ticks >= 1):
        raise ValueError(f"need 0 ≤ rate_hz ≤ 1/period_s and max_ticks ≥ 1, got {rate_hz}, {max_ticks}")
    rng = np.random.default_rng(seed)
    late: dict[int, int] = {}
    drawn = 0  # ticks decided so far

    def delay(i: int) -> int:
        nonlocal drawn
        while drawn <= i:
            if rng.random() < rate_hz * period_s:
                k = int(rng.integers(1, max_ticks + 1))
                late.update({drawn + j: k - j for j in range(k)})
                drawn += k
            else:
                drawn += 1
        return late.get(i, 0)

    return delay


class LockstepRobot:
    def __init__(self, controller: Controller, physics: Physics | None = None, rate_hz: float = 100.0,
                 command_delay: Callable[[int], int] | None = None) -> None:
        self.controller = controller
        self.physics = physics if physics is not None else Physics.load()
        self.period = 1.0 / rate_hz
        self._all = np.arange(len(self.physics.dof_names))
        self._tick = 0
        self._times: list[float] = []
        self._frames: list[np.ndarray] = []
        self.events: list[ControllerEvent] = []
        self.command_delay = command_delay
        self._in_flight: list[tuple[int, np.ndarray]] = []  # (tick it arrives before, command), in order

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
        if self._in_flight and self._in_flight[0][0] <= self._tick:
            arrived = [c for a, c in self._in_flight if a <= self._tick]
            self._in_flight = [(a, c) for a, c in self._in_flight if a > self._tick]
            self._apply(arrived[-1])
        self.physics.step_until(t)
        q, _ = self.physics.state()
        self._times.append(t)
        self._frames.append(q)
        out = self.controller.tick(t, q)
        self.events.extend(out.events)
        late = 0 if self.command_delay is None else int(self.command_delay(self._tick))
        if late <= 0 and not self._in_flight:
            self._apply(out.command)
        elif out.command is not None:  # in order: never before a command sent earlier
            arrives = max(self._tick + 1 + late, self._in_flight[-1][0] if self._in_flight else 0)
            self._in_flight.append((arrives, out.command))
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
