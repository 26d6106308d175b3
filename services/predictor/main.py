"""``ares predict``: predict the rest of every recognized movement on the bus.

Subscribes to joint streams (default ``*/*/joint_states``) and to the classifiers' combined results
(``recognition/*/*``, RecognitionBatch; not the per-primitive keys, so that it does not make every
classifier publish those too). When a primitive is recognized on a stream and its
DOFs start moving, it fits mixing parameters, start and duration to the frames seen so far on
every new frame (least squares against the interpolator's output, warm-started, bounded
iterations; :mod:`shared.prediction`) and publishes a Prediction on
``prediction/{source}/{stream}/{primitive}``: parameters, phase, the predicted rest of the
trajectory, the effector's predicted end position and, once the movement has ended, a final one.

Frames and results go through one bounded queue to one worker thread, in arrival order; a full
queue drops (counted in ``dropped``, reported). Stats: ``update_us_p50/p99/max`` (wall) and
``update_cpu_us_p50`` per update, tracks started/dropped, finals. Bad payloads are reported on
``service/predictor/{instance}/errors`` and skipped.

Run: ``ares predict --connect tcp/127.0.0.1:7447 [--primitives jab hook … | path.json]``
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import zenoh

from shared import ares, keys
from shared.codec import CodecError, decode_message, encode_message, json_encoding
from shared.config import ConfigError, ServiceConfig, load_config
from shared.control.posture import DEFAULT_GUARD_PATH, Posture, PostureFileError
from shared.messages import Prediction, RecognitionBatch
from shared.prediction.model import FitSettings, MovementModel
from shared.prediction.tracker import Predictor, TrackSettings
from shared.primitive import Primitive, PrimitiveFileError, resolve_primitive
from shared.service import Service
from shared.streams import LayoutMapper, decode_single, error_code

DEFAULT_PRIMITIVES = list(ares.PRIMITIVES)
_FRAME, _RESULT = 0, 1


@dataclass
class PredictorConfig(ServiceConfig):
    """Predict the rest of every recognized movement: its mixing parameters, phase and duration,
    the rest of its trajectory and where the effector will end (docs/prediction.md).

    examples:
      ares predict
      ares predict --primitives jab hook --connect tcp/127.0.0.1:7447
    """

    primitives: list[str] = field(default_factory=lambda: list(DEFAULT_PRIMITIVES), metadata={
        "help": "primitives to follow: names in models/primitives/ or .json paths (e.g. the human-fitted punch)"})
    subscribe: list[str] = field(default_factory=lambda: [keys.ALL_JOINT_STATES],
                                 metadata={"help": "joint-stream key expressions to follow"})
    posture: str = field(default=str(DEFAULT_GUARD_PATH), metadata={
        "help": "the robot's rest posture file: the body outside a primitive's DOFs when mapping depth targets"})
    iterations: int = field(default=FitSettings.iterations, metadata={"help": "LM steps per update (warm start)"})
    max_frames: int = field(default=FitSettings.max_frames, metadata={"help": "most frames in one fit (thinned beyond)"})
    end_offset: bool = field(default=FitSettings.end_offset, metadata={"help": "fit a per-DOF end offset too"})
    max_rms_deg: float = field(default=TrackSettings.max_rms_deg, metadata={"help": "drop a track fitting worse than this"})
    move_threshold_deg: float = field(default=TrackSettings.move_threshold_deg, metadata={
        "help": "a movement starts when a DOF moved this much over --lookback-s"})
    lookback_s: float = field(default=TrackSettings.lookback_s, metadata={"help": "window of the movement check, s"})
    recognition_window_s: float = field(default=TrackSettings.recognition_window_s, metadata={
        "help": "a yes decision at most this old (stream time) lets a track start"})
    future_samples: int = field(default=TrackSettings.future_samples, metadata={
        "help": "predicted times from the newest frame to the predicted end"})
    queue: int = field(default=8192, metadata={"help": "capacity of the input queue (frames + results)"})
    max_streams: int = field(default=64, metadata={"help": "most streams followed at once"})
    stream_timeout_s: float = field(default=60.0, metadata={"help": "forget a stream idle this long (wall)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.primitives:
            raise ConfigError("give at least one primitive to follow")
        for name, value, low in (("iterations", self.iterations, 0), ("max_frames", self.max_frames, 4),
                                 ("future_samples", self.future_samples, 1), ("queue", self.queue, 1),
                                 ("max_streams", self.max_streams, 1)):
            if value < low:
                raise ConfigError(f"{name} must be ≥ {low}, got {value}")
        for name in ("max_rms_deg", "move_threshold_deg", "lookback_s", "stream_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.recognition_window_s >= 0:
            raise ConfigError("recognition_window_s must be ≥ 0")

    def fit_settings(self) -> FitSettings:
        return FitSettings(iterations=self.iterations, max_frames=self.max_frames, end_offset=self.end_offset)

    def track_settings(self) -> TrackSettings:
        return TrackSettings(max_rms_deg=self.max_rms_deg, move_threshold_deg=self.move_threshold_deg,
                             lookback_s=self.lookback_s, recognition_window_s=self.recognition_window_s,
                             future_samples=self.future_samples)


def build_predictor(cfg: PredictorConfig) -> Predictor:
    """Load the primitives, the rest posture and the robot model; raises on bad files or settings."""
    from shared.robot import Robot

    robot = Robot.load()
    rest = Posture.load(cfg.posture).vector(ares.DOF_NAMES)
    models = {}
    for arg in cfg.primitives:
        primitive = Primitive.load(resolve_primitive(arg))
        if primitive.name in models:
            raise ValueError(f"two primitives are named {primitive.name!r} ({arg}): predictions would share a key")
        models[primitive.name] = MovementModel(primitive, robot=robot, rest=rest, settings=cfg.fit_settings())
    return Predictor(models, robot=robot, settings=cfg.track_settings(), max_streams=cfg.max_streams)


class PredictorService(Service):
    name = "predictor"

    def __init__(self, config: PredictorConfig, predictor: Predictor) -> None:
        super().__init__(config)
        self.cfg = config
        self.predictor = predictor
        self.mapper = LayoutMapper(ares.DOF_NAMES)
        self.inbox: queue.Queue = queue.Queue(config.queue)
        self._subs: list[zenoh.Subscriber] = []
        self._pubs: dict[tuple[str, str, str], zenoh.Publisher] = {}
        self._seen: dict[tuple[str, str], float] = {}
        self._worker = threading.Thread(target=self._drain, name="predict", daemon=True)
        self._lock = threading.Lock()  # the worker vs. stats and expiry in the main thread
        for name in ("frames_in", "results_in", "dropped", "predictions_published", "finals_published"):
            self.counters[name] = 0

    def start(self) -> None:
        for key in self.cfg.subscribe:
            self._subs.append(self.session.declare_subscriber(key, self._on_frame))
        self._subs.append(self.session.declare_subscriber(keys.ALL_RECOGNITION_BATCHES, self._on_result))
        self._worker.start()
        self.log.info("predicting %s on %s", ", ".join(self.predictor.primitives), ", ".join(self.cfg.subscribe))

    # Zenoh callbacks: copy the payload and queue it; the worker does the rest, in arrival order.
    def _on_frame(self, sample) -> None:
        self._enqueue((_FRAME, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_result(self, sample) -> None:
        self._enqueue((_RESULT, str(sample.key_expr), sample.payload.to_bytes()))

    def _enqueue(self, item) -> None:
        try:
            self.inbox.put_nowait(item)
        except queue.Full:
            with self._lock:
                self.counters["dropped"] += 1
                self.report_error("queue_full", f"input queue full ({self.cfg.queue}): input dropped", item[1])

    def _drain(self) -> None:
        while not self.stop_event.is_set():
            try:
                kind, key, payload = self.inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                with self._lock:
                    self.handle(kind, key, payload)
            except Exception as exc:  # a bug must not silently kill the worker
                self.log.exception("internal error on %s", key)
                with self._lock:
                    self.report_error("internal", f"{type(exc).__name__}: {exc}", key)

    def handle(self, kind: int, key: str, payload: bytes) -> None:
        if kind == _RESULT:
            self.counters["results_in"] += 1
            try:
                batch = decode_message(RecognitionBatch, payload)
            except CodecError as exc:
                self.report_error("decode", str(exc), key)
                return
            # Only yes-decisions matter (they start a track); the tracking model's mixing estimate
            # warm-starts the fit.
            for j, primitive in enumerate(batch.primitives):
                for i, row in enumerate(batch.decision):
                    if row[j]:
                        mixing = batch.mixing[i][j] if batch.mixing is not None else None
                        self.predictor.on_recognition(batch.source, batch.stream, primitive, batch.stamp[i], True,
                                                      batch.phase[i][j], None if mixing is None else np.asarray(mixing))
            return
        self.counters["frames_in"] += 1
        try:
            source, stream = keys.stream_of(key)
        except ValueError as exc:
            self.report_error("bad_key", str(exc), key)
            return
        try:
            seq, stamp, q = decode_single(payload, self.mapper)
        except CodecError as exc:
            self.report_error(error_code(exc), str(exc), key)
            return
        self._seen[(source, stream)] = time.monotonic()
        for message in self.predictor.on_frame(source, stream, seq, stamp, q):
            self._publisher(source, stream, message.primitive).put(encode_message(message))
            self.counters["predictions_published"] += 1
            if message.final:
                self.counters["finals_published"] += 1
                self.log.info("%s/%s %s movement %d: params %s, duration %.3f s, end %s, residual %.2f°",
                              source, stream, message.primitive, message.movement,
                              [round(x, 3) for x in message.params], message.duration_s or 0.0,
                              None if message.end_position is None else [round(x, 3) for x in message.end_position],
                              np.degrees(message.residual_rad))

    def _publisher(self, source: str, stream: str, primitive: str) -> zenoh.Publisher:
        pub = self._pubs.get((source, stream, primitive))
        if pub is None:
            pub = self._pubs[(source, stream, primitive)] = self.session.declare_publisher(
                keys.prediction(source, stream, primitive), encoding=json_encoding(Prediction))
        return pub

    def step(self) -> float:
        now = time.monotonic()
        with self._lock:
            for (source, stream), seen in list(self._seen.items()):
                if now - seen > self.cfg.stream_timeout_s:
                    del self._seen[(source, stream)]
                    self.predictor.forget(source, stream)
                    for k in [k for k in self._pubs if k[:2] == (source, stream)]:
                        self._pubs.pop(k).undeclare()
                    self.log.info("stream %s/%s idle: forgotten", source, stream)
            self.gauges.update(self.predictor.cost_percentiles())
            self.gauges["streams"] = float(len(self.predictor.streams))
            self.gauges["queue"] = float(self.inbox.qsize())
            for name, value in self.predictor.counters.items():
                self.counters[name] = value
        return 0.1

    def publish_stats(self) -> None:
        with self._lock:
            super().publish_stats()

    def shutdown(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._worker.join(5.0)  # the stop event ends it; what is still queued is not processed
        for pub in self._pubs.values():
            pub.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(PredictorConfig, argv, prog="ares predict")
    try:
        predictor = build_predictor(cfg)
    except (PrimitiveFileError, PostureFileError, ValueError, OSError) as exc:
        print(f"ares predict: {exc}", file=sys.stderr)
        return 2
    return PredictorService(cfg, predictor).run()
