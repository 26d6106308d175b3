"""``ares classify <primitive>``: the online classifier of one primitive, for every joint stream on the bus.

Subscribes to joint streams (default ``*/*/joint_states``), keeps per-stream state, and publishes
for every frame (or every ``--publish-every`` frames) a RecognitionResult on
``recognition/{source}/{stream}/{primitive}``, and a DecisionEvent on ``…/{primitive}/events``
whenever the decision changes. The math is :mod:`shared.recognition`; this module is wiring.

Overload policy (see docs/classifier-service.md): each subscription has a bounded receive
queue of ``--queue`` frames. ``--overload backpressure`` (default) blocks Zenoh's receive when
it is full, so frames are dropped upstream by the sender's congestion control;
``drop-oldest`` keeps the newest frames instead (a ring; its wake-up latency is worse). Either
way a lost frame shows up as a gap in its stream's sequence numbers and is counted in
``dropped`` on the stats key — never silently.

Run: ``ares classify jab --connect tcp/127.0.0.1:7447`` · ``ares classify path/to/prim.json --n 2``
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from shared import keys, limits
from shared.config import ConfigError, ServiceConfig, load_config
from shared.primitive import Primitive, PrimitiveFileError, primitive_names, resolve_primitive
from shared.progress import slow_step
from shared.service import Service
from shared.codec import CodecError, json_encoding
from shared.messages import DecisionEvent, RecognitionResult
from shared.streams import (LayoutMapper, ResultEncoder, StreamState, StreamTable, advance, decode_block,
                            decode_single, error_code, split_segments)

OVERLOAD_POLICIES = ("backpressure", "drop-oldest")
#: A stream's frames in one batch below this go frame by frame (push); from here on, as a block
#: (one vectorized decode and one batch call; ~2 µs a frame against ~7 µs, but ~20 µs fixed).
BLOCK_MIN = 4


@dataclass
class ClassifierConfig(ServiceConfig):
    """Recognize one primitive, online, in every joint stream on the bus (paper §V).

    Hears the robot (robot/*/joint_states) and replayed people (mocap/*/joint_states) and publishes,
    per frame, P(primitive | the last n frames) on recognition/{source}/{stream}/{primitive}, and
    an event on …/events when the decision changes. Run one per primitive. The first start on a
    machine compiles the numba kernels (about a minute; `ares warm` does it ahead) and builds the
    primitive's tables (seconds); both are cached under .cache/.

    examples:
      ares classify jab
      ares classify hook --subscribe 'mocap/*/joint_states' --publish-every 10
      ares classify path/to/punch.primitive.json --n 3
      ares classify jab --group jab        # in each replica: they share the streams
    """

    primitive: str = field(default="", metadata={"help": "primitive name (models/primitives/<name>.json) or a file path",
                                                 "positional": True})
    subscribe: list[str] = field(default_factory=lambda: [keys.ALL_JOINT_STATES],
                                 metadata={"help": "joint-stream key expressions to classify (must not overlap)"})
    n: int = field(default=2, metadata={"help": "time points in the classification window"})
    epsilon_deg: float = field(default=0.75, metadata={"help": "joint error tolerance ε, degrees"})
    threshold: float = field(default=0.5, metadata={"help": "decide 'is the primitive' when P(C|X) > threshold"})
    publish_every: int = field(default=1, metadata={"help": "publish a result every N frames of a stream (decision changes always)"})
    queue: int = field(default=8192, metadata={"help": "receive queue capacity per subscription, frames"})
    overload: str = field(default="backpressure", metadata={"help": "when the queue is full: backpressure or drop-oldest",
                                                           "choices": OVERLOAD_POLICIES})
    max_batch: int = field(default=4096, metadata={"help": "most frames taken from the queue per processing step"})
    max_streams: int = field(default=1024, metadata={"help": "most streams tracked at once (memory bound)"})
    stream_timeout_s: float = field(default=60.0, metadata={"help": "forget a stream idle this long"})
    cache_dir: str | None = field(default=None, metadata={"help": "recognition table cache (default <repo>/.cache/recognition)"})
    group: str | None = field(default=None, metadata={
        "help": "share the streams with every classifier started with the same --group: each stream is classified "
                "by one of them (replicas, e.g. docker compose up --scale classifier-jab=3); default: every stream",
        "metavar": "NAME"})
    block_results: bool = field(default=False, metadata={"help": "results use congestion control BLOCK (a slow subscriber then "
                                                                 "slows the classifier) instead of DROP"})

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.primitive:
            raise ConfigError(f"give the primitive to classify: {', '.join(primitive_names())} or a .json path")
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
        if self.overload not in OVERLOAD_POLICIES:
            raise ConfigError(f"overload must be one of {OVERLOAD_POLICIES}, got {self.overload!r}")
        if self.stream_timeout_s <= 0:
            raise ConfigError("stream_timeout_s must be > 0")
        if self.group is not None:
            try:
                keys.chunk(self.group, "group")
            except ValueError as exc:
                raise ConfigError(str(exc)) from None


def build_classifier(primitive: Primitive, cfg: ClassifierConfig):
    """The recognition-core classifier with this config's n, ε and threshold (tables cached on disk)."""
    from shared.recognition import Classifier

    return Classifier(primitive, n=cfg.n, epsilon_deg=cfg.epsilon_deg, threshold=cfg.threshold,
                      cache_dir=Path(cfg.cache_dir) if cfg.cache_dir else None)


class ClassifierService(Service):
    """One primitive's classifier over every joint stream it hears; see the module docstring."""

    name = "classifier"

    def __init__(self, config: ClassifierConfig, classifier) -> None:
        if config.instance is None and config.group is None:
            config.instance = classifier.primitive.name  # one process per primitive (replicas: host-pid)
        super().__init__(config)
        self.cfg = config
        self.clf = classifier
        self.primitive = classifier.primitive.name
        self.mapper = LayoutMapper(classifier.dofs)
        self.table = StreamTable(config.max_streams, config.stream_timeout_s)
        self._lock = threading.Lock()  # worker threads vs. stats/expiry in the main thread
        self._subs: list[zenoh.Subscriber] = []
        self._workers: list[threading.Thread] = []
        self._rate_mark = (time.monotonic(), 0)
        self._congestion = zenoh.CongestionControl.BLOCK if config.block_results else zenoh.CongestionControl.DROP
        self.shares = None  # shared.shares.StreamShares with --group
        for name in ("frames_in", "frames_classified", "results_published", "events_published", "dropped"):
            self.counters[name] = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self.clf.batch(np.zeros((self.clf.n, len(self.clf.dofs))))  # load/compile the numba code before frames arrive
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
        self.log.info("classifying %s (%d DOF, n=%d, ε=%.3g°, threshold=%.3g) on %s", self.primitive,
                      len(self.clf.dofs), self.cfg.n, self.cfg.epsilon_deg, self.cfg.threshold,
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
        for handle in state.extra.values():
            if isinstance(handle, zenoh.Publisher):
                handle.undeclare()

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
            result_key = keys.recognition(source, stream, self.primitive)
        except ValueError as exc:
            self.report_error("bad_key", f"cannot name results for {key!r}: {exc}", key)
            return None
        state = StreamState(source, stream, self.clf.new_stream())
        if not self.table.add(key, state):
            self.report_error("too_many_streams", f"already tracking {self.cfg.max_streams} streams; "
                              f"{key} is ignored until one goes idle", key)
            return None
        state.extra["encoder"] = ResultEncoder(source, stream, self.primitive, self.clf.n)
        state.extra["results"] = self.session.declare_publisher(result_key, congestion_control=self._congestion,
                                                                encoding=json_encoding(RecognitionResult))
        state.extra["events_key"] = keys.recognition_events(source, stream, self.primitive)
        self.log.info("new stream %s/%s", source, stream)
        return state

    def _process_stream(self, key: str, payloads: list[bytes]) -> None:
        if self.shares is not None and not self.shares.owns(key):
            self.counters["frames_not_ours"] += len(payloads)  # another replica of the group classifies them
            gone = self.table.pop(key)
            if gone is not None:  # it was ours: a fresh window if it comes back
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
        self.clf.reset(state.recognizer)
        state.frames = 0
        state.resets += 1

    def _count_jumps(self, key: str, state: StreamState, jumps: int, seq: int) -> None:
        """Seq jumps too large to be losses (shared.limits.seq_gap): counted and reported, not dropped."""
        if jumps:
            self.counters["seq_jumps"] += jumps
            self.report_error("seq_jump", f"seq jumped by more than {limits.MAX_SEQ_GAP} (to {seq} from "
                              f"{state.last_seq}): not counted as dropped frames", key, count=jumps)

    def _one_frame(self, key: str, state: StreamState, payload: bytes) -> None:
        """Per-frame path (a frame or two at a time: low rates, many streams): decode, push, publish."""
        try:
            seq, stamp, q = decode_single(payload, self.mapper)
        except CodecError as exc:
            self.counters["frames_rejected"] += 1
            self.report_error(error_code(exc), str(exc), key)
            return
        jumps = state.seq_jumps
        missing, backwards = advance(state, seq, stamp)
        if backwards:
            self._reset(key, state, seq, stamp)
        elif missing:
            state.dropped += missing
            self.counters["dropped"] += missing
        self._count_jumps(key, state, state.seq_jumps - jumps, seq)
        r = self.clf.push(state.recognizer, q)
        state.last_seq, state.last_stamp = seq, stamp
        state.frames += 1
        self.counters["frames_classified"] += 1
        if not (math.isfinite(r.log_likelihood_ratio) and math.isfinite(r.phase)):
            self.report_error("internal", "classifier returned non-finite values; result withheld", key)
            return
        enc: ResultEncoder = state.extra["encoder"]
        changed = r.decision != state.decision
        if changed or state.frames % self.cfg.publish_every == 0:
            state.extra["results"].put(enc.result(seq, stamp, r.probability, r.log_likelihood_ratio, r.decision,
                                                  r.phase, state.frames))
            self.counters["results_published"] += 1
        if changed:
            state.decision = r.decision
            self._event(state, enc.event(seq, stamp, r.decision, r.probability))

    def _event(self, state: StreamState, payload: bytes) -> None:
        events = state.extra.get("events")
        if events is None:
            events = state.extra["events"] = self.session.declare_publisher(state.extra["events_key"],
                                                                            congestion_control=self._congestion,
                                                                            encoding=json_encoding(DecisionEvent))
        events.put(payload)
        self.counters["events_published"] += 1

    def _block(self, key: str, state: StreamState, payloads: list[bytes]) -> None:
        """Block path (many frames of one stream in a batch): vectorized decode, one classify call."""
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
            self._classify_block(key, state, block.seq[seg.start:seg.stop], block.stamp[seg.start:seg.stop],
                                 block.positions[seg.start:seg.stop])

    def _classify_block(self, key: str, state: StreamState, seq: np.ndarray, stamp: np.ndarray,
                        positions: np.ndarray) -> None:
        first_frame = state.frames + 1
        res = self.clf.batch(positions, state.recognizer)
        count = seq.shape[0]
        state.last_seq, state.last_stamp = int(seq[-1]), float(stamp[-1])
        state.frames += count
        self.counters["frames_classified"] += count
        if not (np.isfinite(res.log_likelihood_ratio).all() and np.isfinite(res.phase).all()):
            self.report_error("internal", "classifier returned non-finite values; results withheld", key)
            return
        decision = res.decision
        prev = np.empty(count, dtype=bool)
        prev[0] = state.decision
        prev[1:] = decision[:-1]
        changes = np.flatnonzero(decision != prev)
        state.decision = bool(decision[-1])
        every = self.cfg.publish_every
        if every == 1:
            rows = range(count)
        else:
            frames = np.arange(first_frame, first_frame + count)
            rows = np.union1d(np.flatnonzero(frames % every == 0), changes).tolist()
        enc: ResultEncoder = state.extra["encoder"]
        put = state.extra["results"].put
        seq_l, stamp_l, prob_l, llr_l, dec_l, phase_l = (seq.tolist(), stamp.tolist(), res.probability.tolist(),
                                                         res.log_likelihood_ratio.tolist(), decision.tolist(),
                                                         res.phase.tolist())
        result = enc.result
        for i in rows:
            put(result(seq_l[i], stamp_l[i], prob_l[i], llr_l[i], dec_l[i], phase_l[i], first_frame + i))
        self.counters["results_published"] += len(rows)
        for i in changes.tolist():
            self._event(state, enc.event(seq_l[i], stamp_l[i], dec_l[i], prob_l[i]))


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(ClassifierConfig, argv, prog="ares classify")
    try:
        primitive = Primitive.load(resolve_primitive(cfg.primitive))
    except PrimitiveFileError as exc:
        print(f"ares classify: {exc}", file=sys.stderr)
        return 2
    try:
        with slow_step(f"loading the recognition kernels and {primitive.name}'s tables (the first run on this machine "
                       "compiles the kernels, about a minute, and builds the tables, seconds; both are cached)"):
            clf = build_classifier(primitive, cfg)
    except ValueError as exc:  # e.g. a setting the recognition core rejects
        print(f"ares classify: cannot build the classifier of {primitive.name}: {exc}", file=sys.stderr)
        return 2
    return ClassifierService(cfg, clf).run()
