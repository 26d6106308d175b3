"""Pacing sim time against the wall clock without accumulating drift.

Every deadline is computed from one absolute start (``start + sim_time``), never as "now + period",
so sleep overshoot and work time do not add up. If the process falls more than ``max_lag_s``
behind (machine suspended, overloaded), the start is moved forward instead of bursting to catch
up; each such rebase is counted.

Usage::

    pacer = Pacer()                     # starts now
    wait = pacer.wait_s(sim_time)       # > 0: sleep this long before simulating up to sim_time
"""

from __future__ import annotations

import time
from collections.abc import Callable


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
