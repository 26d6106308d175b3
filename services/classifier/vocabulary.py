"""The primitives one classifier process hosts: a recognizer per kind, one set of input columns.

A process classifying several primitives decodes each frame once, into the union of the columns
its recognizers need, and runs every recognizer on its columns. The robot's vocabulary that
``ares eval`` measures as one filter (:data:`JOINT_VOCABULARY`: jab, hook, elbow, shield,
uppercut) shares one recognizer; every other primitive gets one of its own, as the evaluation
does for the punch performed by people (its precondition names no posture file; see
docs/recognition.md: a filter mixing them with the robot's primitives is unfair to them). A
primitive the evaluation never measured inside that filter is not put in it either: measured
here, adding the robot's 36-DOF ``punch`` to the five's filter took the five's recall from
94-97 % to 0 % (the punch alone: 96 %, no false positives). Results come back as (T, K) arrays
over ``Vocabulary.primitives``, in the order they were given.

Usage::

    vocab = Vocabulary("tracking", [Primitive.load(p) for p in paths])
    mapper = LayoutMapper(vocab.dof_names)            # one decode into these columns
    state = vocab.new_stream()
    out = vocab.batch(block.positions, block.stamp, state)   # a run of frames
    out = vocab.push(state, frame, stamp)                    # one frame (T = 1)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.recognition.recognizer import make_recognizer, select_columns

ROBOT, PEOPLE = "robot", "people"
#: The robot primitives recognized by one filter together (shared.evaluation's ROBOT_PRIMITIVES,
#: the vocabulary its figures are for).
JOINT_VOCABULARY = ("jab", "hook", "elbow", "shield", "uppercut")


def kind_of(primitive: Primitive, posture_dir: Path = PRIMITIVES_DIR) -> str:
    """``people`` when the precondition names no posture file (fitted from motion capture), else ``robot``."""
    return ROBOT if (Path(posture_dir) / f"{primitive.precondition.posture}.json").is_file() else PEOPLE


def recognizer_of(primitive: Primitive, posture_dir: Path = PRIMITIVES_DIR) -> str:
    """Which recognizer a primitive goes in: ``robot`` (the joint vocabulary's filter), or its own,
    named ``{kind}:{name}`` (people's primitives, and robot primitives outside the joint vocabulary)."""
    kind = kind_of(primitive, posture_dir)
    return ROBOT if kind == ROBOT and primitive.name in JOINT_VOCABULARY else f"{kind}:{primitive.name}"


@dataclass
class Combined:
    """Every hosted primitive's results for T frames: (T, K) arrays; ``mixing`` (T, K, S) and
    ``duration`` (T, K) are None when no recognizer estimates them (NaN where one has no estimate)."""

    probability: np.ndarray
    log_likelihood_ratio: np.ndarray
    decision: np.ndarray
    phase: np.ndarray
    mixing: np.ndarray | None = None
    duration: np.ndarray | None = None

    def finite(self) -> bool:
        return bool(np.isfinite(self.log_likelihood_ratio).all() and np.isfinite(self.phase).all()
                    and np.isfinite(self.probability).all())


class Vocabulary:
    """A recognizer per kind of primitive over one frame layout (see the module docstring)."""

    def __init__(self, model: str, primitives: Sequence[Primitive], **options: Any) -> None:
        if not primitives:
            raise ValueError("give at least one primitive")
        names = [p.name for p in primitives]
        if len(set(names)) != len(names):
            raise ValueError(f"primitives must be distinct, got {names}")
        self.model = model
        self.primitives = tuple(names)
        self.adverbs = tuple(len(p.adverbs) for p in primitives)
        kinds: dict[str, list[int]] = {}
        for i, p in enumerate(primitives):
            kinds.setdefault(recognizer_of(p), []).append(i)
        self.kinds = {kind: tuple(self.primitives[i] for i in members) for kind, members in kinds.items()}
        self.recognizers = [make_recognizer(model, [primitives[i] for i in members], **options)
                            for members in kinds.values()]
        self._where = [np.array(members, dtype=np.intp) for members in kinds.values()]
        union: dict[str, None] = {}
        for rec in self.recognizers:
            union.update(dict.fromkeys(rec.dof_names))
        self.dof_names = tuple(union)
        self._cols = [select_columns(rec.dof_names, self.dof_names) for rec in self.recognizers]
        # a recognizer that reads the columns as they are decoded needs no gather
        self._gather = [not np.array_equal(c, np.arange(len(self.dof_names))) for c in self._cols]
        self._single = len(self.recognizers) == 1 and np.array_equal(self._where[0], np.arange(len(names)))
        probe = self.batch(np.zeros((2, len(self.dof_names))), np.array([0.0, 0.01]), self.new_stream())
        self.estimates = probe.mixing is not None  # and loads/compiles the kernels before frames arrive

    @property
    def n(self) -> int | None:
        """The paper model's window (None for models using all history)."""
        return getattr(getattr(self.recognizers[0], "classifiers", [None])[0], "n", None)

    def one_step_filters(self) -> list[tuple] | None:
        """When a frame of every hosted primitive is one tracking-kernel step per recognizer (each
        recognizer one filter over its columns as decoded: the compiled one-frame path,
        :mod:`services.classifier.compiled`): per recognizer (its filter, its columns among
        ``dof_names``, its primitives' places in ``primitives``); else None."""
        filters = [getattr(rec, "one_step_filter", None) for rec in self.recognizers]
        if any(f is None for f in filters):
            return None
        return [(f, np.asarray(cols, dtype=np.int64), np.asarray(where, dtype=np.int64))
                for f, cols, where in zip(filters, self._cols, self._where)]

    def new_stream(self) -> list:
        return [rec.new_stream() for rec in self.recognizers]

    def reset(self, state: list) -> None:
        for rec, s in zip(self.recognizers, state):
            rec.reset(s)

    def batch(self, positions: np.ndarray, stamps: np.ndarray, state: list) -> Combined:
        """Results for a run of T frames (T, len(dof_names)) rad at ``stamps`` (T,) s, advancing ``state``."""
        outs = []
        for rec, cols, gather, s in zip(self.recognizers, self._cols, self._gather, state):
            outs.append(rec.batch(np.ascontiguousarray(positions[:, cols]) if gather else positions, stamps, s))
        if self._single:
            o = outs[0]
            return Combined(o.probability, o.log_likelihood_ratio, o.decision, o.phase, o.mixing, o.duration)
        return self._merge(outs, len(stamps))

    def push(self, state: list, frame: np.ndarray, stamp: float) -> Combined:
        """One frame (len(dof_names),) rad: the same results as :meth:`batch` (T = 1)."""
        outs = []
        for rec, cols, gather, s in zip(self.recognizers, self._cols, self._gather, state):
            q = frame[cols] if gather else np.ascontiguousarray(frame)
            outs.append(rec.push(s, q, stamp))
        if self._single:
            o = outs[0]
            mixing = getattr(o, "mixing", None)
            duration = getattr(o, "duration", None)
            return Combined(o.probability[None], o.log_likelihood_ratio[None], o.decision[None], o.phase[None],
                            None if mixing is None else mixing[None], None if duration is None else duration[None])
        return self._merge([_as_rows(o) for o in outs], 1)

    def _merge(self, outs: list, t: int) -> Combined:
        k = len(self.primitives)
        out = Combined(np.empty((t, k)), np.empty((t, k)), np.empty((t, k), dtype=bool), np.empty((t, k)))
        smax = max((o.mixing.shape[2] for o in outs if getattr(o, "mixing", None) is not None), default=0)
        if smax:
            out.mixing = np.full((t, k, smax), np.nan)
            out.duration = np.full((t, k), np.nan)
        for o, where in zip(outs, self._where):
            out.probability[:, where] = o.probability
            out.log_likelihood_ratio[:, where] = o.log_likelihood_ratio
            out.decision[:, where] = o.decision
            out.phase[:, where] = o.phase
            if smax and getattr(o, "mixing", None) is not None:
                out.mixing[:, where, :o.mixing.shape[2]] = o.mixing
                out.duration[:, where] = o.duration
        return out


class _Rows:
    __slots__ = ("probability", "log_likelihood_ratio", "decision", "phase", "mixing", "duration")


def _as_rows(o) -> _Rows:
    """A one-frame result (views, (k,) arrays) as (1, k) arrays."""
    r = _Rows()
    r.probability, r.log_likelihood_ratio = o.probability[None], o.log_likelihood_ratio[None]
    r.decision, r.phase = o.decision[None], o.phase[None]
    m, d = getattr(o, "mixing", None), getattr(o, "duration", None)
    r.mixing = None if m is None else m[None]
    r.duration = None if d is None else d[None]
    return r
