"""``ares classify <primitive>…``: online recognition of one or several primitives in every joint stream on the bus.

One process hosts every primitive it is given (``ares classify jab hook elbow shield uppercut``
or ``--all``): one subscription, one decode per frame, and a recognizer per kind of primitive
(``--model tracking``, the default, is one filter over all of a kind; ``--model paper`` is §V's
independent classifiers), through :mod:`shared.recognition.recognizer`. It subscribes to joint
streams (default ``*/*/joint_states``), keeps per-stream state, and publishes per processed run
of a stream's frames one :class:`~shared.messages.RecognitionBatch` on ``recognition/{source}/{stream}``
(every hosted primitive, every frame of the run, numbered by a per-stream ``counter``); per frame
a RecognitionResult on ``recognition/{source}/{stream}/{primitive}`` (by default only while
something subscribes to it: ``--per-primitive``), and a DecisionEvent on ``…/{primitive}/events``
whenever that primitive's decision changes. The math is :mod:`shared.recognition`; this module is wiring.

Overload policy (see docs/classifier-service.md): each subscription has a bounded receive
queue of ``--queue`` frames. ``--overload backpressure`` (default) blocks Zenoh's receive when
it is full, so frames are dropped upstream by the sender's congestion control;
``drop-oldest`` keeps the newest frames instead (a ring; its wake-up latency is worse). Either
way a lost frame shows up as a gap in its stream's sequence numbers and is counted in
``dropped`` on the stats key — never silently.

Run: ``ares classify --all --connect tcp/127.0.0.1:7447`` · ``ares classify jab`` ·
``ares classify jab hook --model paper --n 2``
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from shared import keys, limits
from shared.config import ConfigError, ServiceConfig, load_config
from shared.primitive import Primitive, PrimitiveFileError, primitive_names, resolve_primitive
from shared.progress import slow_step
from shared.service import Service
from shared.codec import CodecError, json_encoding
from shared.messages import DecisionEvent, RecognitionBatch, RecognitionResult
from shared.recognition.recognizer import DEFAULT_MODEL, MODELS
from shared.streams import (BatchEncoder, HeaderCache, LayoutMapper, ResultEncoder, StreamState, StreamTable, advance,
                            decode_block, decode_single, error_code, split_segments)
from services.classifier.compiled import DECODE, FAST, FOLLOW, GENERAL, CompiledStream, CompiledVocabulary
from services.classifier.compiled import warm as warm_compiled
from services.classifier.vocabulary import Combined, Vocabulary

OVERLOAD_POLICIES = ("backpressure", "drop-oldest")
PER_PRIMITIVE = ("matched", "always")
#: A stream's frames in one batch below this go frame by frame (push); from here on, as a block
#: (one vectorized decode and one batch call per recognizer; cheaper a frame, dearer fixed).
BLOCK_MIN = 4


@dataclass
class ClassifierConfig(ServiceConfig):
    """Recognize primitives, online, in every joint stream on the bus.

    Hears the robot (robot/*/joint_states) and replayed people (mocap/*/joint_states). One process
    hosts every primitive given (or --all), with one recognizer per kind (the robot's primitives;
    those performed by people): per run of a stream's frames it publishes every primitive's
    probability, decision and phase in one message on recognition/{source}/{stream}, per frame
    P(primitive | frames) on recognition/{source}/{stream}/{primitive} (while something subscribes
    to it), and an event on …/{primitive}/events when a decision changes. The first start on a
    machine compiles the numba kernels (about a minute; `ares warm` does it ahead) and builds the
    primitives' tables (seconds); both are cached under .cache/.

    examples:
      ares classify --all
      ares classify jab hook elbow shield uppercut
      ares classify jab --model paper --n 3
      ares classify --all --option hold_tolerance_deg=0.05
      ares classify hook --subscribe 'mocap/*/joint_states' --publish-every 10
      ares classify --all --group classifiers   # in each replica: they share the streams
    """

    primitive: list[str] = field(default_factory=list, metadata={
        "help": "primitive names (models/primitives/<name>.json) or file paths", "positional": True, "nargs": "*"})
    all: bool = field(default=False, metadata={"help": "every primitive in models/primitives"})
    model: str = field(default=DEFAULT_MODEL, metadata={"help": "recognizer model", "choices": tuple(sorted(MODELS))})
    option: list[str] = field(default_factory=list, metadata={
        "help": "a model option as KEY=VALUE (value as JSON where it parses), e.g. hold_tolerance_deg=0.05",
        "metavar": "KEY=VALUE"})
    subscribe: list[str] = field(default_factory=lambda: [keys.ALL_JOINT_STATES],
                                 metadata={"help": "joint-stream key expressions to classify (must not overlap)"})
    n: int = field(default=2, metadata={"help": "time points in the classification window (paper model)"})
    epsilon_deg: float = field(default=0.75, metadata={"help": "joint error tolerance ε, degrees (paper model; "
                                                               "tracking with tolerance off)"})
    threshold: float = field(default=0.5, metadata={"help": "decide 'is the primitive' when P > threshold "
                                                            "(paper model; tracking with argmax off)"})
    publish_every: int = field(default=1, metadata={"help": "publish a result every N frames of a stream (decision changes always)"})
    per_primitive: str = field(default="matched", metadata={
        "help": "per-primitive result keys: matched (only while a subscriber matches) or always",
        "choices": PER_PRIMITIVE})
    queue: int = field(default=8192, metadata={"help": "receive queue capacity per subscription, frames"})
    overload: str = field(default="backpressure", metadata={"help": "when the queue is full: backpressure or drop-oldest",
                                                           "choices": OVERLOAD_POLICIES})
    max_batch: int = field(default=4096, metadata={"help": "most frames taken from the queue per processing step"})
    max_streams: int = field(default=1024, metadata={"help": "most streams tracked at once (memory bound)"})
    stream_timeout_s: float = field(default=60.0, metadata={"help": "forget a stream idle this long"})
    cache_dir: str | None = field(default=None, metadata={"help": "recognition table cache (default <repo>/.cache/recognition)"})
    group: str | None = field(default=None, metadata={
        "help": "share the streams with every classifier started with the same --group: each stream is classified "
                "by one of them (replicas, e.g. docker compose up --scale classifier=3); default: every stream",
        "metavar": "NAME"})
    compiled: bool = field(default=True, metadata={
        "help": "take a stream's common frame (tracking model) in one compiled call: decode, filter step, checks "
                "(--no-compiled: the Python path; the same messages)"})
    block_results: bool = field(default=False, metadata={"help": "results use congestion control BLOCK (a slow subscriber then "
                                                                 "slows the classifier) instead of DROP"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.primitive, str):  # one name from a config file or ARES_PRIMITIVE
            self.primitive = [self.primitive] if self.primitive else []
        if self.all and self.primitive:
            raise ConfigError("give primitive names or --all, not both")
        if not self.primitive and not self.all:
            raise ConfigError(f"give the primitives to classify ({', '.join(primitive_names())}, .json paths) or --all")
        if len(set(self.primitive)) != len(self.primitive):
            raise ConfigError(f"a primitive is named twice: {self.primitive}")
        if not self.subscribe:
            raise ConfigError("subscribe needs at least one key expression")
        for name, value, low in (("n", self.n, 1), ("publish_every", self.publish_every, 1), ("queue", self.queue, 1),
                                 ("max_batch", self.max_batch, 1), ("max_streams", self.max_streams, 1)):
            if value < low:
                raise ConfigError(f"{name} must be ≥ {low}, got {value}")
        if not 0.0 < self.epsilon_deg < 90.0:
            raise ConfigError(f"epsilon_deg must be in (0, 90), got {self.epsilon_deg}")
        if not 0.0 <= self.threshold < 1.0:
            raise ConfigError(f"threshold must be in [0, 1), got {self.threshold}")
        if self.model not in MODELS:
            raise ConfigError(f"unknown model {self.model!r}; known: {', '.join(sorted(MODELS))}")
        if self.overload not in OVERLOAD_POLICIES:
            raise ConfigError(f"overload must be one of {OVERLOAD_POLICIES}, got {self.overload!r}")
        if self.per_primitive not in PER_PRIMITIVE:
            raise ConfigError(f"per_primitive must be one of {PER_PRIMITIVE}, got {self.per_primitive!r}")
        if self.stream_timeout_s <= 0:
            raise ConfigError("stream_timeout_s must be > 0")
        self.model_options()  # KEY=VALUE syntax
        if self.group is not None:
            try:
                keys.chunk(self.group, "group")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None

    @property
    def primitive_args(self) -> list[str]:
        return primitive_names() if self.all else list(self.primitive)

    def model_options(self) -> dict[str, Any]:
        """The recognizer's options: n, ε, threshold and the cache (every model takes them), then --option."""
        options: dict[str, Any] = {"n": self.n, "epsilon_deg": self.epsilon_deg, "threshold": self.threshold}
        if self.cache_dir:
            options["cache_dir"] = Path(self.cache_dir)
        for item in self.option:
            key, eq, value = item.partition("=")
            if not eq or not key:
                raise ConfigError(f"--option {item!r} must look like KEY=VALUE")
            try:
                options[key] = json.loads(value)
            except ValueError:
                options[key] = value
        return options


def build_vocabulary(primitives: Sequence[Primitive], cfg: ClassifierConfig) -> Vocabulary:
    """The recognizers of ``cfg.model`` over the primitives, a recognizer per kind (tables cached on disk)."""
    return Vocabulary(cfg.model, primitives, **cfg.model_options())


def build_classifier(primitive: Primitive, cfg: ClassifierConfig):
    """The §V classifier of one primitive with this config's n, ε and threshold (``ares warm`` builds its tables)."""
    from shared.recognition import Classifier

    return Classifier(primitive, n=cfg.n, epsilon_deg=cfg.epsilon_deg, threshold=cfg.threshold,
                      cache_dir=Path(cfg.cache_dir) if cfg.cache_dir else None)


def default_instance(cfg: ClassifierConfig, primitives: Sequence[str]) -> str:
    """One primitive: its name (as before); --all: ``all``; several: their names joined by '-'."""
    if cfg.all:
        return "all"
    joined = "-".join(primitives)
    return joined if len(joined) <= limits.MAX_NAME_CHARS else "classifier"


@dataclass(slots=True)
class Outputs:
    """A stream's publishers and encoders: the combined key, and per primitive its results and events."""

    batch: BatchEncoder
    combined: zenoh.Publisher
    encoders: list[ResultEncoder]
    results: list[zenoh.Publisher]
    events: list[zenoh.Publisher | None]
    events_keys: list[str]
    decision: np.ndarray  # (K,) each primitive's last decision
    wanted: list[bool]  # (K,) whether a subscriber matches each primitive's results key (kept by listeners)
    listeners: list = field(default_factory=list)

    def watch_matching(self) -> None:
        """Keep ``wanted`` current from each results publisher's matching listener (no cost per frame)."""
        for j, pub in enumerate(self.results):
            def changed(status: zenoh.MatchingStatus, j: int = j) -> None:
                self.wanted[j] = status.matching
            self.listeners.append(pub.declare_matching_listener(changed))
            self.wanted[j] = pub.matching_status.matching  # after the listener: no change missed in between

    def close(self) -> None:
        for listener in self.listeners:
            listener.undeclare()
        self.combined.undeclare()
        for pub in self.results:
            pub.undeclare()
        for pub in self.events:
            if pub is not None:
                pub.undeclare()


class ClassifierService(Service):
    """The hosted primitives' recognizers over every joint stream heard; see the module docstring."""

    name = "classifier"

    def __init__(self, config: ClassifierConfig, vocabulary: Vocabulary) -> None:
        if config.instance is None and config.group is None:
            config.instance = default_instance(config, vocabulary.primitives)  # replicas: host-pid
        super().__init__(config)
        self.cfg = config
        self.vocab = vocabulary
        self.primitives = vocabulary.primitives
        self.mapper = LayoutMapper(vocabulary.dof_names)  # one decode into every recognizer's columns
        self.table = StreamTable(config.max_streams, config.stream_timeout_s)
        self._lock = threading.Lock()  # worker threads vs. stats/expiry in the main thread
        self._subs: list[zenoh.Subscriber] = []
        self._workers: list[threading.Thread] = []
        self._rate_mark = (time.monotonic(), 0)
        self._congestion = zenoh.CongestionControl.BLOCK if config.block_results else zenoh.CongestionControl.DROP
        self._always = config.per_primitive == "always"
        self._n = vocabulary.n or 1
        self.shares = None  # shared.shares.StreamShares with --group
        #: the compiled one-frame path (services.classifier.compiled), when the vocabulary has one
        self._compiled = CompiledVocabulary.of(vocabulary)
        # numba loads (or compiles) the message writer and the frame path now, not at the first frame
        warm_compiled(vocabulary, frame_path=self._compiled is not None and config.compiled)
        for name in ("frames_in", "frames_classified", "frames_compiled", "batches_published", "results_published",
                     "events_published", "dropped"):
            self.counters[name] = 0
        for p in self.primitives:
            self.counters[f"results_published.{p}"] = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self.cfg.group is not None:
            from shared.shares import StreamShares

            self.shares = StreamShares(self.session, self.cfg.group, self.instance)
        for key in self.cfg.subscribe:
            channel = (zenoh.handlers.RingChannel(self.cfg.queue) if self.cfg.overload == "drop-oldest"
                       else zenoh.handlers.FifoChannel(self.cfg.queue))
            sub = self.session.declare_subscriber(key, channel)
            self._subs.append(sub)
            worker = threading.Thread(target=self._drain, args=(sub.handler, key), name=f"classify:{key}", daemon=True)
            self._workers.append(worker)
            worker.start()
        kinds = "; ".join(f"{kind}: {', '.join(names)}" for kind, names in self.vocab.kinds.items())
        self.log.info("recognizing %s (model %s, %d DOF) on %s", kinds, self.vocab.model, len(self.vocab.dof_names),
                      ", ".join(self.cfg.subscribe))

    def step(self) -> float:
        now = time.monotonic()
        with self._lock:
            for key, state in self.table.expire(now):
                self._release(state)
                self.log.info("stream %s idle for %.0f s: forgotten", key, self.cfg.stream_timeout_s)
            self.gauges["streams"] = float(len(self.table))
            if self.shares is not None:
                self.gauges["group_members"] = float(len(self.shares.members))
            self.gauges["layouts"] = float(len(self.mapper))
            t0, n0 = self._rate_mark
            if now - t0 >= 1.0:
                self.gauges["frames_in_per_s"] = (self.counters["frames_in"] - n0) / (now - t0)
                self._rate_mark = (now, self.counters["frames_in"])
        return 0.1

    def shutdown(self) -> None:
        if self.shares is not None:
            self.shares.close()  # the others take this one's streams over at once
        for sub in self._subs:
            sub.undeclare()  # ends the channel: a blocked recv() raises and its worker returns
        for worker in self._workers:
            worker.join(5.0)
        with self._lock:
            for state in self.table.values():
                self._release(state)

    @staticmethod
    def _release(state: StreamState) -> None:
        out: Outputs | None = state.extra.get("out")
        if out is not None:
            out.close()

    def publish_stats(self) -> None:
        with self._lock:
            super().publish_stats()

    # ------------------------------------------------------------------ hot path
    def _drain(self, handler, key: str) -> None:
        """Block for a frame, take whatever else is queued (up to max_batch), process it as one batch."""
        limit = self.cfg.max_batch
        while True:
            try:
                batch = [handler.recv()]
                while len(batch) < limit:
                    sample = handler.try_recv()
                    if sample is None:
                        break
                    batch.append(sample)
            except zenoh.ZError:
                return  # subscriber undeclared: shutting down (frames still queued are not classified)
            try:
                with self._lock:
                    self.process(batch)
            except Exception as exc:  # a bug must not silently kill the worker
                self.log.exception("internal error while classifying a batch from %s", key)
                with self._lock:
                    self.report_error("internal", f"{type(exc).__name__}: {exc}", key)

    def process(self, samples: Sequence[zenoh.Sample]) -> None:
        """Group a batch by stream key, preserving each stream's order, and classify each group."""
        groups: dict[str, list[bytes]] = {}
        for sample in samples:
            key = str(sample.key_expr)
            group = groups.get(key)
            if group is None:
                groups[key] = [sample.payload.to_bytes()]
            else:
                group.append(sample.payload.to_bytes())
        self.counters["frames_in"] += len(samples)
        for key, payloads in groups.items():
            self._process_stream(key, payloads)

    def _stream(self, key: str) -> StreamState | None:
        state = self.table.get(key)
        if state is not None:
            return state
        try:
            source, stream = keys.stream_of(key)
            combined_key = keys.recognition_batch(source, stream)
            result_keys = [keys.recognition(source, stream, p) for p in self.primitives]
        except ValueError as exc:
            self.report_error("bad_key", f"cannot name results for {key!r}: {exc}", key)
            return None
        state = StreamState(source, stream, self.vocab.new_stream())
        if not self.table.add(key, state):
            self.report_error("too_many_streams", f"already tracking {self.cfg.max_streams} streams; "
                              f"{key} is ignored until one goes idle", key)
            return None
        declare = self.session.declare_publisher
        state.extra["out"] = Outputs(
            batch=BatchEncoder(source, stream, self.instance, self.vocab.model, self.primitives,
                               self.vocab.adverbs if self.vocab.estimates else None),
            combined=declare(combined_key, congestion_control=self._congestion, encoding=json_encoding(RecognitionBatch)),
            encoders=[ResultEncoder(source, stream, p, self._n) for p in self.primitives],
            results=[declare(k, congestion_control=self._congestion, encoding=json_encoding(RecognitionResult))
                     for k in result_keys],
            events=[None] * len(self.primitives),
            events_keys=[k + "/events" for k in result_keys],
            decision=np.zeros(len(self.primitives), dtype=bool),
            wanted=[True] * len(self.primitives))
        state.extra["header"] = HeaderCache()
        state.extra["compiled"] = None if self._compiled is None or not self.cfg.compiled else self._compiled.stream(
            state.recognizer, state.extra["header"], self.mapper, state.extra["out"].batch)
        if not self._always:
            state.extra["out"].watch_matching()
        self.log.info("new stream %s/%s", source, stream)
        return state

    def _process_stream(self, key: str, payloads: list[bytes]) -> None:
        if self.shares is not None and not self.shares.owns(key):
            self.counters["frames_not_ours"] += len(payloads)  # another replica of the group classifies them
            gone = self.table.pop(key)
            if gone is not None:  # it was ours: a fresh state if it comes back
                self._release(gone)
            return
        state = self._stream(key)
        if state is None:
            self.counters["frames_rejected"] += len(payloads)
            return
        state.last_seen = time.monotonic()
        if len(payloads) < BLOCK_MIN:
            for payload in payloads:
                self._one_frame(key, state, payload)
        else:
            self._block(key, state, payloads)

    def _reset(self, key: str, state: StreamState, seq: int, stamp: float) -> None:
        self.report_error("time_backwards", f"time went back from {state.last_stamp!r} s to {stamp!r} s "
                          f"(seq {seq}): stream state reset", key)
        self.vocab.reset(state.recognizer)
        state.frames = 0
        state.resets += 1

    def _count_jumps(self, key: str, state: StreamState, jumps: int, seq: int) -> None:
        """Seq jumps too large to be losses (shared.limits.seq_gap): counted and reported, not dropped."""
        if jumps:
            self.counters["seq_jumps"] += jumps
            self.report_error("seq_jump", f"seq jumped by more than {limits.MAX_SEQ_GAP} (to {seq} from "
                              f"{state.last_seq}): not counted as dropped frames", key, count=jumps)

    def _one_frame(self, key: str, state: StreamState, payload: bytes) -> None:
        """Per-frame path (a frame or two at a time: low rates, many streams): decode, push, publish;
        the common frame in one compiled call (services.classifier.compiled), the rest as before."""
        fast: CompiledStream | None = state.extra["compiled"]
        if fast is not None and fast.ready():
            out: Outputs = state.extra["out"]
            write = self.cfg.publish_every == 1 and True not in out.wanted  # the combined message is all
            outcome, seq, stamp, end = fast.step(payload, state.last_seq, state.last_stamp, out.decision,
                                                 state.frames + 1, write)
            if outcome == FAST or outcome == GENERAL:
                state.last_seq, state.last_stamp = seq, stamp
                state.frames += 1
                self.counters["frames_classified"] += 1
                self.counters["frames_compiled"] += 1
                if end:
                    out.batch.counter += 1
                    out.combined.put(out.batch.buffer[:end].tobytes())
                    self.counters["batches_published"] += 1
                else:
                    self._publish(key, state, np.array([seq], dtype=np.int64), np.array([stamp]), fast.combined)
                return
            if outcome == FOLLOW:  # decoded into fast.q; a first frame, a gap or time going back
                self._classify(key, state, seq, stamp, fast.q)
                return
            if outcome != DECODE:  # cannot happen after frame_step's checks: a bug, reported as internal
                raise RuntimeError(f"the tracking kernel refused checked frame seq {seq} at {stamp} s (status {outcome})")
        try:
            seq, stamp, q = decode_single(payload, self.mapper, state.extra["header"])
        except CodecError as exc:
            self.counters["frames_rejected"] += 1
            self.report_error(error_code(exc), str(exc), key)
            return
        self._classify(key, state, seq, stamp, q)

    def _classify(self, key: str, state: StreamState, seq: int, stamp: float, q: np.ndarray) -> None:
        """One decoded frame: the stream's bookkeeping (gaps, time going back), the recognizers, publish."""
        jumps = state.seq_jumps
        missing, backwards = advance(state, seq, stamp)
        if backwards:
            self._reset(key, state, seq, stamp)
        elif missing:
            state.dropped += missing
            self.counters["dropped"] += missing
        self._count_jumps(key, state, state.seq_jumps - jumps, seq)
        res = self.vocab.push(state.recognizer, q, stamp)
        state.last_seq, state.last_stamp = seq, stamp
        state.frames += 1
        self.counters["frames_classified"] += 1
        out: Outputs = state.extra["out"]
        if self.cfg.publish_every == 1 and True not in out.wanted:  # the combined message is all
            message = out.batch.encode_common(seq, stamp, state.frames, res.probability, res.log_likelihood_ratio,
                                              res.decision, res.phase, res.mixing, res.duration, out.decision)
            if message is not None:  # the common frame: values finite, no decision changed
                out.combined.put(message)
                self.counters["batches_published"] += 1
                return
        self._publish(key, state, np.array([seq], dtype=np.int64), np.array([stamp]), res)

    def _block(self, key: str, state: StreamState, payloads: list[bytes]) -> None:
        """Block path (many frames of one stream in a batch): vectorized decode, one batch call per recognizer."""
        block = decode_block(payloads, self.mapper)
        for bad in block.bad:
            self.counters["frames_rejected"] += bad.count
            self.report_error(bad.code, bad.detail, key, count=bad.count)
        if len(block) == 0:
            return
        jumps = state.seq_jumps
        segments, missing = split_segments(state, block.seq, block.stamp)
        if missing:
            state.dropped += missing
            self.counters["dropped"] += missing
        self._count_jumps(key, state, state.seq_jumps - jumps, int(block.seq[-1]))
        for seg in segments:
            if seg.reset:
                self._reset(key, state, int(block.seq[seg.start]), float(block.stamp[seg.start]))
            seq, stamp = block.seq[seg.start:seg.stop], block.stamp[seg.start:seg.stop]
            res = self.vocab.batch(block.positions[seg.start:seg.stop], stamp, state.recognizer)
            count = seq.shape[0]
            state.last_seq, state.last_stamp = int(seq[-1]), float(stamp[-1])
            state.frames += count
            self.counters["frames_classified"] += count
            self._publish(key, state, seq, stamp, res)

    def _publish(self, key: str, state: StreamState, seq: np.ndarray, stamp: np.ndarray, res: Combined) -> None:
        """The combined message, the per-primitive results (when wanted) and the decision events of T frames
        that end at frame ``state.frames`` of the stream. Few numpy calls: at a frame a batch, each costs."""
        probability, llr, phase, decision = res.probability, res.log_likelihood_ratio, res.phase, res.decision
        # one reduction for all three (values are bounded, so the sum is finite exactly when they all are)
        if not math.isfinite(float(probability.sum() + llr.sum() + phase.sum())):
            # a state that produced NaN would produce it for every later frame: start the stream afresh
            self.report_error("internal", "recognizer returned non-finite values; results withheld and the "
                              "stream's state reset", key)
            self.vocab.reset(state.recognizer)
            state.resets += 1
            return
        if float(probability.max()) > 1.0:
            probability = np.minimum(probability, 1.0)  # rounding never leaves [0, 1] in a message
        out: Outputs = state.extra["out"]
        count = seq.shape[0]
        first_frame = state.frames - count + 1
        if count == 1:
            changed = decision != out.decision  # (1, K), broadcast
        else:
            changed = np.empty_like(decision)
            changed[0] = decision[0] != out.decision
            np.not_equal(decision[1:], decision[:-1], out=changed[1:])
        out.decision[:] = decision[-1]
        frames = np.arange(first_frame, first_frame + count)
        every = self.cfg.publish_every
        on_schedule = None if every == 1 else frames % every == 0
        if on_schedule is None:
            sel = slice(None)
        else:
            sel = np.flatnonzero(on_schedule | changed.any(axis=1))
            if not sel.size:
                sel = None
        if sel is not None:
            for message in out.batch.encode(seq[sel], stamp[sel], frames[sel], probability[sel], llr[sel],
                                            decision[sel], phase[sel],
                                            None if res.mixing is None else res.mixing[sel],
                                            None if res.duration is None else res.duration[sel]):
                out.combined.put(message)
                self.counters["batches_published"] += 1
        changes = changed.any(axis=0).tolist()  # (K,) which primitives' decisions changed in these frames
        if any(out.wanted) or any(changes):
            self._per_primitive(out, seq, stamp, frames, probability, res, changed, changes, on_schedule)

    def _per_primitive(self, out: Outputs, seq, stamp, frames, probability, res: Combined, changed: np.ndarray,
                       changes: list[bool], on_schedule: np.ndarray | None) -> None:
        seq_l, stamp_l, frames_l = seq.tolist(), stamp.tolist(), frames.tolist()
        prob_c, dec_c = probability.T.tolist(), res.decision.T.tolist()  # per primitive
        llr_c = phase_c = None
        everything = range(len(seq_l))
        for j, primitive in enumerate(self.primitives):
            if out.wanted[j]:
                if llr_c is None:
                    llr_c, phase_c = res.log_likelihood_ratio.T.tolist(), res.phase.T.tolist()
                rows = everything if on_schedule is None else np.flatnonzero(on_schedule | changed[:, j]).tolist()
                p_l, llr_l, d_l, ph_l = prob_c[j], llr_c[j], dec_c[j], phase_c[j]
                enc, put = out.encoders[j], out.results[j].put
                if res.mixing is not None:
                    mix = res.mixing[:, j, :self.vocab.adverbs[j]]
                    dur = res.duration[:, j]
                    ok_l = (np.isfinite(mix).all(axis=1) & np.isfinite(dur)).tolist()
                    mix_l, dur_l = mix.tolist(), dur.tolist()
                    for i in rows:
                        ok = ok_l[i]
                        put(enc.result_estimates(seq_l[i], stamp_l[i], p_l[i], llr_l[i], d_l[i], ph_l[i], frames_l[i],
                                                 mix_l[i] if ok else None, dur_l[i] if ok else None))
                else:
                    result = enc.result
                    for i in rows:
                        put(result(seq_l[i], stamp_l[i], p_l[i], llr_l[i], d_l[i], ph_l[i], frames_l[i]))
                self.counters["results_published"] += len(rows)
                self.counters[f"results_published.{primitive}"] += len(rows)
            if changes[j]:
                enc = out.encoders[j]
                self._events(out, j, [enc.event(seq_l[i], stamp_l[i], dec_c[j][i], prob_c[j][i])
                                      for i in np.flatnonzero(changed[:, j]).tolist()])

    def _events(self, out: Outputs, j: int, payloads: list[bytes]) -> None:
        events = out.events[j]
        if events is None:
            events = out.events[j] = self.session.declare_publisher(out.events_keys[j], congestion_control=self._congestion,
                                                                    encoding=json_encoding(DecisionEvent))
        for payload in payloads:
            events.put(payload)
        self.counters["events_published"] += len(payloads)
        self.counters[f"events_published.{self.primitives[j]}"] += len(payloads)


def load_primitives(names: Sequence[str]) -> list[Primitive]:
    """The primitive files of ``names`` (names in models/primitives or paths); PrimitiveFileError names the bad one."""
    prims = [Primitive.load(resolve_primitive(name)) for name in names]
    seen: dict[str, str] = {}
    for arg, p in zip(names, prims):
        if p.name in seen:
            raise PrimitiveFileError(f"{arg} and {seen[p.name]} are both the primitive {p.name!r}")
        seen[p.name] = arg
    return prims


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(ClassifierConfig, argv, prog="ares classify")
    try:
        primitives = load_primitives(cfg.primitive_args)
    except PrimitiveFileError as exc:
        print(f"ares classify: {exc}", file=sys.stderr)
        return 2
    names = ", ".join(p.name for p in primitives)
    try:
        with slow_step(f"loading the recognition kernels and the tables of {names} (the first run on this machine "
                       "compiles the kernels, about a minute, and builds the tables, seconds; both are cached)"):
            vocab = build_vocabulary(primitives, cfg)
    except (ValueError, TypeError) as exc:  # e.g. a setting or option the recognition core rejects
        print(f"ares classify: cannot build the {cfg.model} recognizer of {names}: {exc}", file=sys.stderr)
        return 2
    return ClassifierService(cfg, vocab).run()
