"""Recognizers: every primitive's decision for whole-body joint frames, behind one interface.

A *recognizer* takes frames of Ares joint angles (the 132 DOF of ``shared.ares.DOF_NAMES``, or
any superset of the columns it needs, named by ``dof_names``) with their times, and returns for
every frame and every primitive of its vocabulary the probability, the decision, the phase and
(where the model has it) the estimated mixing parameters. The evaluation harness, the classifier
service and the tests all go through this interface, so models can be swapped by name.

Models are registered by name in :data:`MODELS` (a factory registry, as dm_control's suites):

* ``paper`` — §V exactly: one independent :class:`~shared.recognition.Classifier` per primitive,
  each over its own primitive's DOFs, decision P(C|X) > threshold. Times are not used.
* ``tracking`` (:data:`DEFAULT_MODEL`) — a forward filter over the whole body: rest at the
  precondition posture, other motion, and one hypothesis per (primitive, onset) that follows the
  movement's mixing point and rate (:mod:`shared.recognition.tracking`, docs/recognition.md). Every
  improvement over §V is an option (``timing``, ``joint``, ``whole_body``, ``tolerance``,
  ``rest``, ``argmax``) for the ablation; it estimates the mixing parameters and the duration.

Usage::

    rec = make_recognizer("paper", [Primitive.load(p) for p in paths], n=2)
    state = rec.new_stream()
    out = rec.batch(frames, times, state)      # frames (T, len(rec.dof_names)) rad, times (T,) s
    out.decision[:, rec.primitives.index("jab")]
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from shared.primitive import Primitive


@dataclass
class RecognizerOutput:
    """Per-frame results for k primitives: arrays of shape (T, k); the optional ones are None when
    the model has no such estimate (and NaN where it has none for that frame and primitive):
    ``mixing`` (T, k, S) estimated mixing parameters (adverbs, in the primitive's adverb order),
    ``duration`` (T, k) estimated duration of the movement in seconds, ``hypotheses`` (T,) how
    many hypotheses the model followed at each frame (its cost)."""

    probability: np.ndarray
    decision: np.ndarray
    phase: np.ndarray
    log_likelihood_ratio: np.ndarray
    mixing: np.ndarray | None = None
    duration: np.ndarray | None = None
    hypotheses: np.ndarray | None = None

    def __len__(self) -> int:
        return self.probability.shape[0]


class Recognizer(Protocol):
    """What every model provides (see the module docstring)."""

    model: str
    primitives: tuple[str, ...]
    dof_names: tuple[str, ...]

    def new_stream(self) -> Any: ...

    def reset(self, state: Any) -> None: ...

    def batch(self, frames: np.ndarray, times: np.ndarray, state: Any | None = None) -> RecognizerOutput: ...


def _union_dofs(primitives: Sequence[Primitive]) -> tuple[str, ...]:
    seen: dict[str, None] = {}
    for p in primitives:
        for d in p.dofs:
            seen.setdefault(d)
    return tuple(seen)


def check_frames(frames: np.ndarray, times: np.ndarray, width: int, dof_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Frames (T, width) float64 and times (T,) float64, finite, with times non-decreasing."""
    from shared.recognition.classifier import RecognitionInputError

    arr = np.ascontiguousarray(frames, dtype=np.float64)
    t = np.ascontiguousarray(times, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise RecognitionInputError(f"frames must have shape (T, {width}) for the DOFs {list(dof_names)[:4]}…, got {arr.shape}")
    if t.shape != (arr.shape[0],):
        raise RecognitionInputError(f"times must have shape ({arr.shape[0]},), got {t.shape}")
    if not np.isfinite(arr).all():
        r, d = np.argwhere(~np.isfinite(arr))[0]
        raise RecognitionInputError(f"frame {r} has a non-finite value ({arr[r, d]}) in column {d} ({dof_names[d]})")
    if not np.isfinite(t).all() or (t.size > 1 and np.any(np.diff(t) < 0)):
        raise RecognitionInputError("times must be finite and non-decreasing")
    return arr, t


class PaperRecognizer:
    """§V exactly: k independent classifiers, each over its own primitive's DOFs (P(C|X) > threshold)."""

    model = "paper"

    def __init__(self, primitives: Sequence[Primitive], *, n: int = 2, epsilon_deg: float = 0.75,
                 threshold: float = 0.5, **options: Any) -> None:
        from shared.recognition.classifier import Classifier

        if not primitives:
            raise ValueError("a recognizer needs at least one primitive")
        self.classifiers = [Classifier(p, n=n, epsilon_deg=epsilon_deg, threshold=threshold, **options)
                            for p in primitives]
        self.primitives = tuple(p.name for p in primitives)
        self.dof_names = _union_dofs(primitives)
        index = {d: i for i, d in enumerate(self.dof_names)}
        self._columns = [np.array([index[d] for d in p.dofs], dtype=np.intp) for p in primitives]

    def new_stream(self) -> list:
        return [c.new_stream() for c in self.classifiers]

    def reset(self, state: list) -> None:
        for c, s in zip(self.classifiers, state):
            c.reset(s)

    def push(self, state: list, frame: np.ndarray, time: float) -> RecognizerOutput:
        """One frame (len(dof_names),) rad, incrementally (``time`` unused): :meth:`batch`'s results
        for it, as (k,) arrays (``mixing``/``duration`` None: the model has no such estimate)."""
        q = np.asarray(frame, dtype=np.float64)
        if q.shape != (len(self.dof_names),):
            from shared.recognition.classifier import RecognitionInputError

            raise RecognitionInputError(f"frame must have shape ({len(self.dof_names)},), got {q.shape}")
        rows = [clf.push(st, q[cols]) for clf, cols, st in zip(self.classifiers, self._columns, state)]
        return RecognizerOutput(np.array([r.probability for r in rows]), np.array([r.decision for r in rows]),
                                np.array([r.phase for r in rows]), np.array([r.log_likelihood_ratio for r in rows]))

    def batch(self, frames: np.ndarray, times: np.ndarray, state: list | None = None) -> RecognizerOutput:
        arr, _ = check_frames(frames, times, len(self.dof_names), self.dof_names)
        state = self.new_stream() if state is None else state
        k, T = len(self.classifiers), arr.shape[0]
        out = RecognizerOutput(np.empty((T, k)), np.empty((T, k), dtype=bool), np.empty((T, k)), np.empty((T, k)))
        for i, (clf, cols, st) in enumerate(zip(self.classifiers, self._columns, state)):
            r = clf.batch(arr[:, cols], st)
            out.probability[:, i] = r.probability
            out.decision[:, i] = r.decision
            out.phase[:, i] = r.phase
            out.log_likelihood_ratio[:, i] = r.log_likelihood_ratio
        return out


def _tracking(primitives: Sequence[Primitive], **options: Any) -> Recognizer:
    from shared.recognition.tracking import TrackingRecognizer

    return TrackingRecognizer(primitives, **options)


RecognizerFactory = Callable[..., Recognizer]
#: Model name → factory(primitives, **options). Add a model by adding an entry.
MODELS: dict[str, RecognizerFactory] = {"paper": PaperRecognizer, "tracking": _tracking}
#: The model the evaluation and the services use unless told otherwise.
DEFAULT_MODEL = "tracking"


def make_recognizer(model: str, primitives: Sequence[Primitive], **options: Any) -> Recognizer:
    """The recognizer ``model`` over ``primitives``; unknown names raise ValueError listing the known."""
    try:
        factory = MODELS[model]
    except KeyError:
        raise ValueError(f"unknown recognizer model {model!r}; known: {', '.join(sorted(MODELS))}") from None
    return factory(primitives, **options)


def select_columns(dof_names: Sequence[str], available: Sequence[str]) -> np.ndarray:
    """Indices into ``available`` (e.g. ares.DOF_NAMES) of each of ``dof_names``; ValueError names what is missing."""
    index = {d: i for i, d in enumerate(available)}
    missing = [d for d in dof_names if d not in index]
    if missing:
        raise ValueError(f"frames lack the DOFs {missing}")
    return np.array([index[d] for d in dof_names], dtype=np.intp)
