"""Pacing sim time: against the wall clock without accumulating drift, or in lockstep with the
controller's commands.

Every deadline is computed from one absolute start (``start + sim_time``), never as "now + period",
so sleep overshoot and work time do not add up. If the process falls more than ``max_lag_s``
behind (machine suspended, overloaded), the start is moved forward instead of bursting to catch
up; each such rebase is counted.

Usage::

    pacer = Pacer()                     # starts now
    wait = pacer.wait_s(sim_time)       # > 0: sleep this long before simulating up to sim_time

    gate = CommandGate()                # lockstep: the command subscriber calls gate.arrived(stamp)
    gate.wait(stamp, timeout_s=1.0)     # True once a command for tick ``stamp`` (or later) has arrived
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

#: Commands carry the stamp of the tick they answer, copied from the joint state: equal floats,
#: but a command computed from a rounded stamp still counts.
STAMP_TOLERANCE_S = 1e-9


class Pacer:
    def __init__(self, max_lag_s: float = 0.5, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.start = clock()
        self.max_lag_s = max_lag_s
        self.rebases = 0
        self.lag_s = 0.0

    def wait_s(self, sim_time: float) -> float:
        """Seconds until ``sim_time`` is due on the wall clock (≤ 0: due now or late)."""
        now = self.clock()
        wait = self.start + sim_time - now
        self.lag_s = max(0.0, -wait)
        if -wait > self.max_lag_s:
            self.start += -wait  # give up the backlog rather than run a burst to catch up
            self.rebases += 1
            return 0.0
        return wait

    def drift_s(self, sim_time: float) -> float:
        """Sim time minus wall time since the start (positive: sim ahead)."""
        return sim_time - (self.clock() - self.start)


class CommandGate:
    """Lockstep: the simulator publishes tick k, then waits here until the command for it has come.

    The controller answers every joint_states frame with one command stamped with that frame's sim
    time (``shared.control.controller``), so "the command for tick k" is the first command whose
    stamp is at least tick k's. :meth:`arrived` is called from the command subscriber *after* the
    targets are stashed, so a tick that passes the gate steps with them: the run is deterministic
    for a given command sequence, whatever the wall-clock timing.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest = float("-inf")
        self.arrivals = 0

    def arrived(self, stamp: float) -> None:
        with self._cond:
            self.arrivals += 1
            if stamp > self._latest:
                self._latest = stamp
            self._cond.notify_all()

    def latest(self) -> float:
        with self._cond:
            return self._latest

    def wait(self, stamp: float, timeout_s: float) -> bool:
        """Block until a command stamped ≥ ``stamp`` has arrived (True) or ``timeout_s`` passed (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._latest >= stamp - STAMP_TOLERANCE_S, timeout=timeout_s)
