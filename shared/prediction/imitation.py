"""Imitation: turn the final prediction of a movement seen on a stream into a perform request, so
the robot does the same primitive with the fitted parameters and duration (the perceptuo-motor
premise of the paper: what is recognized can be executed).

Several primitives may have followed one movement to its end (the classifiers of the same arm
accept each other's frames); their final predictions are grouped by overlapping time spans and
the one fitting best (lowest RMS residual) wins, once ``grace_s`` (wall time) has passed since the
first of the group arrived. A winner fitting worse than ``max_rms_deg`` is not imitated.

The request, ``by="target"`` (default): the effector's predicted end position (the prediction's
``end_position``: forward kinematics of the predicted end angles with the seen body's own posture
elsewhere, so for a human's retargeted stream it is where the human's fist ended, trunk turn
included), which the controller reaches through the primitive's adverbs (its target space) and
its IK refinement. ``by="params"``: the fitted adverbs as mixing parameters (pure interpolation;
an adverb axis the exemplars do not span then has no effect; a primitive seen on a human has the
human's adverb box, not the robot's). Either way the duration is the fitted one, clipped to what
the controller accepts, and a target or parameters just outside the performed primitive's range
(its file's adverb min/max, when ``ranges`` are given) are clipped into it: the robot then does
the nearest movement it can (an end seen 1 cm beyond the range, from the physics, is no reason
to refuse).

Usage::

    planner = ImitationPlanner()
    planner.add(prediction, now=time.monotonic())       # every Prediction of the imitated stream
    for choice in planner.due(time.monotonic()):
        perform(session, "ares", choice.request)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared.messages import PerformRequest, Prediction
from shared.primitive import PRIMITIVES_DIR, Primitive, PrimitiveFileError, resolve_primitive

BY = ("target", "params")


@dataclass(frozen=True)
class ImitationSettings:
    by: str = "target"
    max_rms_deg: float = 3.0
    grace_s: float = 0.15
    min_duration_s: float = 0.1
    max_duration_s: float = 5.0
    id_prefix: str = "imitate"

    def __post_init__(self) -> None:
        if self.by not in BY:
            raise ValueError(f"by must be one of {BY}, got {self.by!r}")
        if not (self.max_rms_deg > 0 and self.grace_s >= 0 and 0 < self.min_duration_s <= self.max_duration_s):
            raise ValueError("need max_rms_deg > 0, grace_s ≥ 0 and 0 < min_duration_s ≤ max_duration_s")


@dataclass
class Choice:
    """What the planner decided for one movement."""

    request: PerformRequest | None  # None: nothing good enough to imitate
    chosen: Prediction
    candidates: list[Prediction]
    reason: str = ""


@dataclass
class _Group:
    first_seen: float
    span: tuple[float, float]
    finals: list[Prediction] = field(default_factory=list)


def span_of(p: Prediction) -> tuple[float, float]:
    start = p.start_time if p.start_time is not None else p.stamp
    duration = p.duration_s if p.duration_s is not None else 0.0
    return float(start), float(start + duration)


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return min(a[1], b[1]) - max(a[0], b[0]) > 0.0


class ImitationPlanner:
    """Groups final predictions per movement and builds the request for the best; see the module docstring."""

    def __init__(self, settings: ImitationSettings = ImitationSettings(),
                 ranges: Callable[[str], np.ndarray | None] | None = None) -> None:
        """``ranges(primitive)`` → (S, 2) [min, max] of the adverbs the robot accepts, or None."""
        self.settings = settings
        self.ranges = ranges
        self._groups: list[_Group] = []
        self._done: list[tuple[float, float]] = []  # spans already imitated (late finals of them are ignored)
        self._count = 0

    def add(self, prediction: Prediction, now: float) -> bool:
        """Take one prediction; True if it is a final one that joined a pending movement."""
        if not prediction.final:
            return False
        span = span_of(prediction)
        if any(_overlap(span, done) for done in self._done):
            return False
        for group in self._groups:
            if _overlap(span, group.span):
                group.finals.append(prediction)
                group.span = (min(group.span[0], span[0]), max(group.span[1], span[1]))
                return True
        self._groups.append(_Group(now, span, [prediction]))
        return True

    def due(self, now: float) -> list[Choice]:
        """Decisions for the movements whose grace period has passed."""
        ready = [g for g in self._groups if now - g.first_seen >= self.settings.grace_s]
        self._groups = [g for g in self._groups if g not in ready]
        out = []
        for group in ready:
            self._done.append(group.span)
            best = min(group.finals, key=lambda p: p.residual_rad)
            out.append(self.choose(best, group.finals))
        del self._done[:-64]  # bounded: only recent movements can still overlap
        return out

    def choose(self, best: Prediction, candidates: list[Prediction]) -> Choice:
        st = self.settings
        rms_deg = math.degrees(best.residual_rad)
        if rms_deg > st.max_rms_deg:
            return Choice(None, best, candidates, f"best fit {best.primitive} is {rms_deg:.2f}° RMS off "
                                                  f"(limit {st.max_rms_deg}°): not imitated")
        try:
            request = self.request(best)
        except ValueError as exc:
            return Choice(None, best, candidates, str(exc))
        return Choice(request, best, candidates, f"{best.primitive} fits best ({rms_deg:.2f}° RMS) of "
                                                 f"{sorted({c.primitive for c in candidates})}")

    def request(self, p: Prediction) -> PerformRequest:
        """The perform request that repeats the movement of prediction ``p`` (see the module docstring)."""
        st = self.settings
        if p.duration_s is None:
            raise ValueError(f"prediction of {p.primitive} has no fitted duration")
        duration = float(np.clip(p.duration_s, st.min_duration_s, st.max_duration_s))
        self._count += 1
        rid = f"{st.id_prefix}-{p.source}-{p.stream}-{p.movement}-{self._count}"[:128]
        if st.by == "params":
            return PerformRequest(primitive=p.primitive, params=self._clip(p.primitive, p.params), duration_s=duration,
                                  id=rid)
        if p.end_position is None:
            raise ValueError(f"prediction of {p.primitive} has no predicted end position (no effector): "
                             "imitate it by params")
        return PerformRequest(primitive=p.primitive, target=self._clip(p.primitive, p.end_position),
                              duration_s=duration, id=rid)

    def _clip(self, primitive: str, values: list[float]) -> list[float]:
        box = self.ranges(primitive) if self.ranges is not None else None
        if box is None or box.shape != (len(values), 2):
            return [float(v) for v in values]
        return [float(v) for v in np.clip(values, box[:, 0], box[:, 1])]


class PrimitiveRanges:
    """``ranges`` for the planner: each primitive's adverb range from its file in ``directory``
    (the controller's), read when first asked; None for a primitive without a file there."""

    def __init__(self, directory: Path = PRIMITIVES_DIR) -> None:
        self.directory = Path(directory)
        self._ranges: dict[str, np.ndarray | None] = {}

    def __call__(self, name: str) -> np.ndarray | None:
        if name not in self._ranges:
            try:
                self._ranges[name] = Primitive.load(resolve_primitive(name, self.directory)).adverb_ranges
            except PrimitiveFileError:
                self._ranges[name] = None  # not clipped: the controller's reply will say what is wrong
        return self._ranges[name]
