"""Which joint-state stamps the controller believes: the sim clock as it runs, not one stray frame.

Every joint_states frame is a control tick at its stamp. A frame that does not continue the clock
(backwards beyond a rounding tolerance, or forwards by more than ``max_step_s``) is rejected,
unless ``confirm`` frames in a row continue from it: then it is a new timeline (the simulator was
restarted or reset) and is adopted. So a single spoofed or stale stamp can neither preempt a
movement (old stamp) nor end it early (future stamp), and a real reset is followed within a
tenth of a second at 100 Hz.

Usage::

    clock = ClockGuard(max_step_s=0.5, confirm=10)
    verdict = clock.check(stamp)   # "ok", "reset" (new timeline adopted) or "rejected"
    clock.reason                   # why the last frame was rejected
"""

from __future__ import annotations

BACK_TOLERANCE_S = 1e-6  # a repeated frame (same stamp, rounding) is not time going back


class ClockGuard:
    def __init__(self, max_step_s: float = 0.5, confirm: int = 10) -> None:
        if not max_step_s > 0 or confirm < 1:
            raise ValueError("need max_step_s > 0 and confirm ≥ 1")
        self.max_step_s = max_step_s
        self.confirm = confirm
        self.last: float | None = None
        self.reason = ""
        self._candidate: float | None = None
        self._seen = 0

    def restart(self) -> None:
        """Believe the next stamp whatever it is (after an outage: nothing left to continue)."""
        self.last, self._candidate, self._seen = None, None, 0

    def _continues(self, last: float, stamp: float) -> bool:
        return -BACK_TOLERANCE_S <= stamp - last <= self.max_step_s

    def check(self, stamp: float) -> str:
        if self.last is None:
            self.last, self._candidate = stamp, None
            return "ok"
        if self._continues(self.last, stamp):
            self.last, self._candidate, self._seen = max(self.last, stamp), None, 0
            return "ok"
        if self._candidate is not None and self._continues(self._candidate, stamp):
            self._seen += 1
        else:
            self._seen = 1
        self._candidate = stamp
        if self._seen >= self.confirm:
            self.last, self._candidate, self._seen = stamp, None, 0
            return "reset"
        step = stamp - self.last
        self.reason = (f"stamp {stamp:.4f} s does not continue the sim clock at {self.last:.4f} s "
                       f"({'back' if step < 0 else 'ahead'} {abs(step):.4f} s; believed after {self.confirm} "
                       "frames in a row continue it)")
        return "rejected"
