"""Recognition of primitives (paper §V): a Bayesian classifier over sampled mixture spaces.

Usage::

    from shared.recognition import Classifier
    clf = Classifier(primitive, n=2)           # tables built once, cached in .cache/recognition/
    result = clf.batch(frames)                  # (T, j) radians → per-frame arrays
    state = clf.new_stream(); clf.push(state, frame)
"""

from shared.recognition.classifier import (
    BatchResult,
    Classifier,
    FrameResult,
    RecognitionInputError,
    StreamState,
)
from shared.recognition.sampling import SamplingSettings, sample_mixture_space
from shared.recognition.tables import Tables, log_uniform

__all__ = [
    "BatchResult",
    "Classifier",
    "FrameResult",
    "RecognitionInputError",
    "SamplingSettings",
    "StreamState",
    "Tables",
    "log_uniform",
    "sample_mixture_space",
]
