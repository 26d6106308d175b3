"""Per-frame ground truth: which movement (if any) each frame of a stream belongs to.

A *movement* is one labelled interval of a stream: the robot performing a primitive (from the
controller's ``started`` event to its ``finished`` or ``preempted`` event) or a human punch (a
segment of a mocap clip). Every other frame — rests at the guard, returns to the guard,
transitions, anything a person does between strikes — is labelled :data:`NONE`. Both ends are
inclusive: the frame stamped at ``started.start_time`` (the guard itself, the movement's phase 0)
and the frame stamped at ``finished.sim_time`` (the tick that sends its final pose) belong to it.

Usage::

    movements = movements_from_events(events)        # ControllerEvents, any order
    labels = label_frames(times, movements)           # (T,) str: primitive name or "none"
    onset = onset_mask(times, movements, 0.1)         # (T,) bool: the first 100 ms of each movement
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from shared.messages import ControllerEvent

NONE = "none"
#: Frame times are float sim or source times: a frame "at" an event's time may differ by rounding.
TIME_TOLERANCE_S = 1e-6
LABEL_DTYPE = "<U32"


class LabelError(ValueError):
    """An event sequence or segment list that does not describe non-overlapping movements."""


@dataclass(frozen=True)
class Movement:
    """One labelled interval [start, end] (s, inclusive) of a stream."""

    label: str
    start: float
    end: float
    id: str = ""
    completed: bool = True  # False: preempted, or still running when the stream ended
    hand: str = ""  # "left" / "right" for human strikes

    def __post_init__(self) -> None:
        if not (np.isfinite(self.start) and np.isfinite(self.end)) or self.end < self.start:
            raise LabelError(f"movement {self.id or self.label}: end {self.end} is before start {self.start}")
        if self.label == NONE:
            raise LabelError(f"movement {self.id}: {NONE!r} is the label of frames outside movements")


def movements_from_events(events: Iterable[ControllerEvent], stream_end: float | None = None) -> list[Movement]:
    """Movements from the controller's events: each ``started`` paired with the ``finished`` or
    ``preempted`` event of the same id. A movement still running at the end of the events ends at
    ``stream_end`` (``completed=False``); without ``stream_end`` that is an error. Requests preempted
    before they started (no ``start_time``) never moved the robot and are ignored."""
    ordered = sorted(events, key=lambda e: e.sim_time)  # stable: one tick's events keep their order
    running: dict[str, ControllerEvent] = {}
    out: list[Movement] = []
    for ev in ordered:
        if ev.kind == "started":
            if ev.start_time is None:
                raise LabelError(f"started event of {ev.id!r} at {ev.sim_time} s has no start_time")
            if ev.id in running:
                raise LabelError(f"{ev.id!r} started twice (at {running[ev.id].start_time} and {ev.start_time} s)")
            running[ev.id] = ev
        elif ev.kind in ("finished", "preempted"):
            began = running.pop(ev.id, None)
            if began is None:
                if ev.kind == "preempted" and ev.start_time is None:
                    continue  # dropped from the queue: never performed
                raise LabelError(f"{ev.kind} event of {ev.id!r} at {ev.sim_time} s without a started event")
            out.append(Movement(began.primitive, float(began.start_time), float(ev.sim_time), ev.id,
                                completed=ev.kind == "finished"))
    for ev in running.values():
        if stream_end is None:
            raise LabelError(f"{ev.id!r} ({ev.primitive}) started at {ev.start_time} s and never ended")
        out.append(Movement(ev.primitive, float(ev.start_time), float(stream_end), ev.id, completed=False))
    out.sort(key=lambda m: m.start)
    check_disjoint(out)
    return out


def check_disjoint(movements: Sequence[Movement]) -> None:
    for a, b in zip(movements, movements[1:]):
        if b.start <= a.end - TIME_TOLERANCE_S:
            raise LabelError(f"movements overlap: {a.id or a.label} [{a.start}, {a.end}] and "
                             f"{b.id or b.label} [{b.start}, {b.end}]")


def movement_index(times: np.ndarray, movements: Sequence[Movement]) -> np.ndarray:
    """(T,) int: the index of the movement each frame belongs to, −1 for none."""
    times = np.asarray(times, dtype=np.float64)
    out = np.full(times.shape, -1, dtype=np.int64)
    for i, m in enumerate(movements):
        lo = np.searchsorted(times, m.start - TIME_TOLERANCE_S, side="left")
        hi = np.searchsorted(times, m.end + TIME_TOLERANCE_S, side="right")
        out[lo:hi] = i
    return out


def label_frames(times: np.ndarray, movements: Sequence[Movement]) -> np.ndarray:
    """(T,) labels: the movement's label for frames inside one (ends inclusive), else :data:`NONE`."""
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or (times.size > 1 and np.any(np.diff(times) < 0)):
        raise LabelError("frame times must be a non-decreasing 1-D array")
    labels = np.full(times.shape, NONE, dtype=LABEL_DTYPE)
    index = movement_index(times, movements)
    names = np.array([m.label for m in movements] or [NONE], dtype=LABEL_DTYPE)
    inside = index >= 0
    labels[inside] = names[index[inside]]
    return labels


def onset_mask(times: np.ndarray, movements: Sequence[Movement], onset_s: float = 0.1) -> np.ndarray:
    """(T,) bool: frames in the first ``onset_s`` of a movement (start ≤ t < start + onset_s)."""
    times = np.asarray(times, dtype=np.float64)
    mask = np.zeros(times.shape, dtype=bool)
    for m in movements:
        lo = np.searchsorted(times, m.start - TIME_TOLERANCE_S, side="left")
        hi = np.searchsorted(times, min(m.start + onset_s - TIME_TOLERANCE_S, m.end + TIME_TOLERANCE_S), side="left")
        mask[lo:hi] = True
    return mask
