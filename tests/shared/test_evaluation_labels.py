"""Ground truth from the controller's events and from segments (shared.evaluation.labels)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.evaluation.labels import (NONE, LabelError, Movement, label_frames, movement_index, movements_from_events,
                                      onset_mask)
from shared.messages import ControllerEvent


def ev(kind: str, t: float, id: str = "", primitive: str = "", start: float | None = None) -> ControllerEvent:
    return ControllerEvent(kind=kind, id=id, primitive=primitive, sim_time=t, start_time=start)


# A hand-written run at 100 Hz: the guard, a jab, its return, a hook queued and started later,
# a shield preempted by the clock going back, and a request dropped from the queue.
EVENTS = [
    ev("posture_achieved", 1.00),
    ev("accepted", 0.50, "j", "jab"),
    ev("started", 1.20, "j", "jab", start=1.20),
    ev("posture_lost", 1.20),
    ev("accepted", 1.25, "h", "hook"),
    ev("finished", 1.60, "j", "jab", start=1.20),
    ev("posture_achieved", 2.50),
    ev("started", 2.80, "h", "hook", start=2.80),
    ev("finished", 3.30, "h", "hook", start=2.80),
    ev("started", 4.00, "s", "shield", start=4.00),
    ev("preempted", 4.25, "s", "shield", start=4.00),
    ev("preempted", 4.25, "q", "uppercut"),  # was only queued: never moved
]


def test_labels_from_a_hand_written_event_sequence():
    times = np.round(np.arange(0, 500) * 0.01, 10)
    rng = np.random.default_rng(3)
    movements = movements_from_events(rng.permutation(np.array(EVENTS, dtype=object)).tolist())  # any order
    assert [(m.id, m.label, m.start, m.end, m.completed) for m in movements] == [
        ("j", "jab", 1.20, 1.60, True), ("h", "hook", 2.80, 3.30, True), ("s", "shield", 4.00, 4.25, False)]
    labels = label_frames(times, movements)
    at = lambda t: labels[int(round(t * 100))]  # noqa: E731
    # both ends inclusive; the frame before and after are none
    assert (at(1.19), at(1.20), at(1.60), at(1.61)) == (NONE, "jab", "jab", NONE)
    assert (at(2.79), at(2.80), at(3.30), at(3.31)) == (NONE, "hook", "hook", NONE)
    assert (at(4.00), at(4.25), at(4.26)) == ("shield", "shield", NONE)
    assert (labels == "jab").sum() == 41 and (labels == "hook").sum() == 51 and (labels == "shield").sum() == 26
    assert (labels == NONE).sum() == 500 - 41 - 51 - 26  # rests, returns and transitions
    onset = onset_mask(times, movements, 0.1)
    assert onset.sum() == 30 and onset[120:130].all() and not onset[130] and not onset[119]
    assert movement_index(times, movements)[[119, 120, 160, 161, 280]].tolist() == [-1, 0, 0, -1, 1]


def test_float_stamps_still_hit_their_frames():
    times = np.arange(300) * 0.01  # 1.2 is 1.2000000000000002 here
    m = movements_from_events([ev("started", 1.2, "a", "jab", 1.2), ev("finished", 1.5, "a", "jab", 1.2)])
    labels = label_frames(times, m)
    assert np.flatnonzero(labels == "jab").tolist() == list(range(120, 151))


def test_a_movement_running_at_the_end_needs_the_stream_end():
    events = [ev("started", 1.0, "a", "jab", 1.0)]
    with pytest.raises(LabelError, match="never ended"):
        movements_from_events(events)
    (m,) = movements_from_events(events, stream_end=1.3)
    assert (m.end, m.completed) == (1.3, False)


@pytest.mark.parametrize("events, message", [
    ([ev("finished", 1.0, "a", "jab", 0.5)], "without a started"),
    ([ev("started", 1.0, "a", "jab", 1.0), ev("started", 1.1, "a", "jab", 1.1)], "started twice"),
    ([ev("started", 1.0, "a", "jab", 1.0), ev("started", 1.1, "b", "hook", 1.1),
      ev("finished", 1.2, "a", "jab", 1.0), ev("finished", 1.3, "b", "hook", 1.1)], "overlap"),
    ([ev("started", 1.0, "a", "jab")], "no start_time"),
])
def test_inconsistent_events_are_errors(events, message):
    with pytest.raises(LabelError, match=message):
        movements_from_events(events)


def test_movement_checks_and_empty_streams():
    with pytest.raises(LabelError, match="before start"):
        Movement("jab", 2.0, 1.0)
    with pytest.raises(LabelError, match="label of frames outside"):
        Movement(NONE, 1.0, 2.0)
    assert label_frames(np.zeros(0), []).shape == (0,)
    assert (label_frames(np.arange(5.0), []) == NONE).all()
    with pytest.raises(LabelError, match="non-decreasing"):
        label_frames(np.array([0.0, 2.0, 1.0]), [])
