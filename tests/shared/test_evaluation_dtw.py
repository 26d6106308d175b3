"""The DTW baseline finds its own exemplars, rejects the guard, and its threshold is tuned."""

from __future__ import annotations

import numpy as np
import pytest

from shared import ares
from shared.control.posture import Posture
from shared.evaluation.dtw import DtwSpotter, tune_threshold
from shared.evaluation.evaluate import ROBOT_PRIMITIVES, robot_primitives
from shared.evaluation.labels import NONE, Movement, label_frames

RATE = 100.0


@pytest.fixture(scope="module")
def stream():
    """Every exemplar of the five primitives, each from the guard and back to it after 0.3 s of rest."""
    prims = robot_primitives()
    guard = Posture.load().vector(ares.DOF_NAMES)
    frames, movements, t = [np.tile(guard, (30, 1))], [], 0.30
    for p in prims:
        cols = [ares.DOF_NAMES.index(d) for d in p.dofs]
        for e, ex in enumerate(p.exemplars):
            m = int(round(ex.duration_s * RATE)) + 1
            q = np.tile(guard, (m, 1))
            q[:, cols] = p.exemplar_trajectory(e, np.linspace(0, 1, m))
            frames.append(q)
            movements.append(Movement(p.name, t, t + (m - 1) / RATE, f"{p.name}{e}"))
            t += m / RATE
            frames.append(np.tile(guard, (30, 1)))
            t += 0.30
    frames = np.vstack(frames)
    times = np.arange(len(frames)) / RATE
    return prims, frames, times, movements


def test_each_exemplar_is_found_at_its_end_and_the_guard_is_rejected(stream):
    prims, frames, times, movements = stream
    spotter = DtwSpotter(prims, RATE)
    scores = spotter.scores(frames)
    assert scores.shape == (len(frames), 5)
    index = {round(t, 6): i for i, t in enumerate(times)}
    for m in movements:
        end = index[round(m.end, 6)]
        k = ROBOT_PRIMITIVES.index(m.label)
        assert scores[end, k] < 1e-6, (m.id, scores[end])  # its own exemplar: an exact match
        assert np.argmin(scores[end]) == k
    labels = label_frames(times, movements)
    decisions = DtwSpotter.decide(scores, threshold=np.radians(1.0))
    for m in movements:
        assert decisions[index[round(m.end, 6)], ROBOT_PRIMITIVES.index(m.label)]
    # at the guard (the first 30 frames, before any movement) the gate keeps every score out
    assert np.all(np.isinf(scores[:30])) and not decisions[:30].any()
    assert decisions.sum(axis=1).max() <= 1  # at most one primitive at a time
    th, acc = tune_threshold([scores], [labels], ROBOT_PRIMITIVES)
    assert acc >= 0.8 and th > 0
    assert acc >= max(np.mean(labels == NONE), 0.0)  # at least as good as always saying no


def test_input_checks():
    prims = robot_primitives()[:1]
    with pytest.raises(ValueError, match="rate_hz"):
        DtwSpotter(prims, 0.0)
    with pytest.raises(ValueError, match="at least one"):
        DtwSpotter([], 100.0)
    with pytest.raises(ValueError, match=r"\(T, 132\)"):
        DtwSpotter(prims, 100.0).scores(np.zeros((5, 12)))
