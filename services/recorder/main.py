"""``ares record``: subscribe to the system's keys and write everything into MCAP (and Rerun).

Pipeline: Zenoh FIFO subscriptions (no Python callbacks, so Zenoh's threads never wait for the
GIL) -> main thread polls and decodes (:class:`~shared.recording.topics.Decoder`) -> a writer
thread appends to :class:`~shared.recording.mcap_sink.McapSink` (zstd compression releases the
GIL, so it overlaps decoding) and, optionally, a Rerun thread logs a bounded queue.

Run: ``ares record --mcap run.mcap --rrd run.rrd``  ·  SIGTERM/Ctrl-C finishes the files.
"""

from __future__ import annotations

import json
import platform
import socket
import time
from collections.abc import Sequence
from dataclasses import asdict
from importlib.metadata import PackageNotFoundError, version

import numpy as np
import zenoh

from services.recorder.config import RecorderConfig, expand, is_loopback_address
from shared import limits, ros2
from shared.bus import sample_time_ns
from shared.config import load_config
from shared.recording.figures import resolve
from shared.recording.mcap_sink import McapSink, McapWriterThread
from shared.recording.topics import BLOCK_MIN, CONTIGUOUS_SEQ, JOINT_STATE, Decoded, Decoder, joint_block
from shared.service import Service

POLL_BATCH = 4096
DELETE = zenoh.SampleKind.DELETE
PUT = zenoh.SampleKind.PUT
#: After a poll that took fewer than BUSY_BATCH samples, wait IDLE_WAIT_S: the FIFOs gather the
#: next few ms of samples, so joint frames come in blocks (cheap per frame) instead of ones and twos
#: (what an eager loop gets at 20k frames/s). A recorder can afford the few ms.
IDLE_WAIT_S = 0.005
BUSY_BATCH = 512
MCAP_BEHIND = 2000  # messages waiting for the MCAP writer beyond which Rerun pauses


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("ares-primitives", "eclipse-zenoh", "mcap", "rerun-sdk", "mujoco", "numpy", "pydantic"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


class Recorder(Service):
    name = "recorder"

    def __init__(self, config: RecorderConfig) -> None:
        super().__init__(config)
        self.config: RecorderConfig = config
        self.decoder = Decoder()
        self.subscribers: list[zenoh.Subscriber] = []
        self.liveliness_sub: zenoh.Subscriber | None = None
        # The handlers (FIFO channels) outlive their subscribers: shutdown drains them after undeclaring.
        self.handlers: list = []
        self.liveliness_handler = None
        self.writer: McapWriterThread | None = None
        self.rerun = None  # shared.recording.rerun_log.RerunThread when enabled
        self.started_wall = time.time()
        self._last_seq: limits.BoundedDict = limits.BoundedDict(limits.MAX_TRACKED_KEYS)
        self.foxglove = None  # shared.recording.foxglove.FoxgloveScene when MCAP and --foxglove
        self._channel_metadata: limits.BoundedDict = limits.BoundedDict(limits.MAX_TRACKED_KEYS)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        cfg = self.config
        meta = {"versions": json.dumps(versions()), "config": json.dumps(asdict(cfg)),
                "host": socket.gethostname(), "instance": self.instance,
                "started_wall_time": repr(self.started_wall), "keys": json.dumps(cfg.keys)}
        if cfg.mcap:
            sink = McapSink(expand(cfg.mcap, self.started_wall), chunk_bytes=cfg.chunk_bytes,
                            chunk_seconds=cfg.chunk_seconds, rotate_bytes=cfg.rotate_bytes,
                            rotate_seconds=cfg.rotate_seconds, compression=cfg.compression, metadata=meta)
            self.writer = McapWriterThread(sink)
            self.writer.start()
            if cfg.foxglove:
                self.foxglove = self._foxglove_scene(cfg)
        self._warn_overlaps(cfg.keys)
        for key in cfg.keys:
            sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(cfg.queue_capacity))
            self.subscribers.append(sub)
            self.handlers.append(sub.handler)
        if cfg.liveliness:
            self.liveliness_sub = self.session.liveliness().declare_subscriber(
                "service/**", zenoh.handlers.FifoChannel(10_000), history=True)
            self.liveliness_handler = self.liveliness_sub.handler
        # Rerun (model, primitives, sinks) takes seconds to set up; the subscriptions above already
        # buffer everything in their FIFOs meanwhile, so both outputs get it all.
        if cfg.rerun_enabled:
            from shared.recording.rerun_log import RerunThread  # rerun loads only when asked for

            rrd = expand(cfg.rrd, self.started_wall) if cfg.rrd else None
            if cfg.rerun_serve and not is_loopback_address(cfg.rerun_bind):
                self.log.warning("Rerun gRPC server on %s:%d is reachable from other hosts and has no "
                                 "authentication: anyone who can reach it sees the recording (--rerun-allow-remote)",
                                 cfg.rerun_bind, cfg.rerun_port)
            self.rerun = RerunThread.from_config(cfg, rrd, self.log)
            if self.writer is not None:
                writer = self.writer
                self.rerun.behind = lambda: writer.pending > MCAP_BEHIND
            self.rerun.start()
        self.log.info("recording %s into %s", ", ".join(cfg.keys),
                      ", ".join(str(x) for x in (self.writer.sink.path if self.writer else None,
                                                 cfg.rrd, cfg.rerun_connect) if x) or "Rerun (serve)")

    def _foxglove_scene(self, cfg: RecorderConfig):
        from shared.recording.foxglove import FoxgloveScene
        from shared.robot import Robot

        try:
            return FoxgloveScene(Robot.load(resolve(cfg.robot_model)), hz=cfg.foxglove_hz, max_streams=cfg.foxglove_streams)
        except Exception as exc:  # a missing or broken model: record anyway, without the 3D robot
            self.log.warning("cannot load robot model %s (%s): no robot for Foxglove's 3D panel", cfg.robot_model, exc)
            return None

    def _warn_overlaps(self, key_list: Sequence[str]) -> None:
        exprs = [zenoh.KeyExpr(k) for k in key_list]
        for i, a in enumerate(exprs):
            for b in exprs[i + 1:]:
                if a.intersects(b):
                    self.log.warning("keys %s and %s overlap: samples on both are recorded twice", a, b)

    def step(self) -> float:
        got = self.poll()
        if self.writer is not None:
            if self.writer.error is not None:
                self.log.error("MCAP writer failed: %s; stopping", self.writer.error)
                self.stop()
            self.gauges["mcap_queue"] = self.writer.pending
            self.gauges["mcap_bytes"] = float(self.writer.sink.bytes_written)
            self.counters["written"] = self.writer.sink.stats.messages
            self.counters["chunks"] = self.writer.sink.stats.chunks
        if self.foxglove is not None:
            self.counters["foxglove_skipped"] = self.foxglove.skipped
        if self.rerun is not None:
            self.counters["rerun_logged"] = self.rerun.logged
            self.counters["rerun_dropped"] = self.rerun.dropped
            self.counters["rerun_skipped"] = self.rerun.logger.skipped
        return 0.0 if got >= BUSY_BATCH else IDLE_WAIT_S

    def poll(self) -> int:
        """Take what the subscriptions hold (up to a batch each), decode it and hand it on."""
        got = 0
        if self.writer is not None and self.writer.pending >= self.config.mcap_queue:
            # The writer is a full queue behind: leave samples in Zenoh's bounded FIFOs (back-pressure
            # to the publishers) rather than grow this process; counted, never dropped here.
            self.counters["writer_full"] += 1
            return 0
        for handler in list(self.handlers):
            # joint frames are gathered by payload size and written as blocks (one vectorized decode,
            # CDR encoding and MCAP append for all streams' frames); everything else as it comes
            runs: dict[int, list] = {}
            for _ in range(POLL_BATCH):
                try:
                    sample = handler.try_recv()
                except zenoh.ZError:  # closed (subscriber undeclared) and empty
                    self.handlers.remove(handler)
                    break
                if sample is None:
                    break
                got += 1
                key = str(sample.key_expr)
                if sample.kind == PUT and self.decoder.kind(key) == JOINT_STATE:
                    payload = sample.payload.to_bytes()
                    runs.setdefault(len(payload), []).append((key, payload, sample))
                else:
                    self.handle_sample(sample, key)
            for frames in runs.values():
                self.handle_joints(frames)
        self.counters["received"] += got
        while self.liveliness_handler is not None:
            try:
                sample = self.liveliness_handler.try_recv()
            except zenoh.ZError:
                self.liveliness_handler = None
                break
            if sample is None:
                break
            now = time.time_ns()
            self.emit(self.decoder.liveliness(str(sample.key_expr), sample.kind == PUT, now), now)
            got += 1
        if got and self.writer is not None:
            self.writer.wake.set()
        return got

    def handle_joints(self, frames: list[tuple[str, bytes, zenoh.Sample]]) -> None:
        """Joint frames of one payload size (key, payload, sample), in arrival order: as one block
        when they are alike, else one by one."""
        block = None
        if len(frames) >= BLOCK_MIN:
            block = joint_block(self.decoder, [f[0] for f in frames], [f[1] for f in frames])
        if block is None:
            for key, payload, sample in frames:
                self.handle_sample(sample, key, payload)
            return
        now = time.time_ns()
        log_ns = np.fromiter((sample_time_ns(f[2], now) for f in frames), np.int64, len(frames))
        odd, last = block_steps(block.keys, block.seqs.tolist(), self._last_seq.get)
        for key, prev, seq in odd:
            self._count_gap(key, prev, seq)
        for key, seq in last.items():
            self._last_seq[key] = seq
        metadata = {}
        for key, (_, _, sample) in zip(block.keys, frames):
            if key not in metadata:
                metadata[key] = self._metadata(key, sample)
        if self.writer is not None:
            self.writer.put_block(block, log_ns, metadata)
        if self.foxglove is not None or self.rerun is not None:
            fox = self.foxglove
            for i, (key, t) in enumerate(zip(block.keys, log_ns.tolist())):
                if self.rerun is None and not fox.due(key, t):
                    continue  # its pose is rate-limited away: no need to build the frame's state
                state = block.state(i)
                if fox is not None:
                    for extra in fox.records(key, state, t):
                        self.emit(extra, t)
                if self.rerun is not None:
                    self.rerun.put(Decoded(key, block.schema, b"", int(block.publish_ns[i]),
                                           int(block.sequences[i]), state), t)

    def handle_sample(self, sample: zenoh.Sample, key: str | None = None, payload: bytes | None = None) -> None:
        # Log time: when the sample was published (its Zenoh timestamp), not when this loop got to
        # it, so a backlog (the first seconds, a burst) keeps its real spacing.
        now = sample_time_ns(sample, time.time_ns())
        key = str(sample.key_expr) if key is None else key
        if sample.kind == DELETE:
            from shared.recording.topics import raw

            rec = raw(key, b"", now, "delete", "a DELETE sample (no payload)")
        else:
            rec = self.decoder.decode(key, sample.payload.to_bytes() if payload is None else payload, now)
        if rec.error is not None:
            self.counters["raw"] += 1
            self.report_error(rec.error, rec.detail, key)
        elif self.decoder.kind(key) in CONTIGUOUS_SEQ:
            self._check_gap(key, rec.value.seq)
            if self.foxglove is not None and rec.schema == ros2.JOINT_STATE:
                rec.extra += tuple(self.foxglove.records(key, rec.value, now))
        self.emit(rec, now, self._metadata(rec.topic, sample))

    def _check_gap(self, key: str, seq: int) -> None:
        """Count frames missing before this one on a stream whose seq is contiguous (joint frames):
        what Zenoh dropped upstream, or what the publisher never sent. A restart (seq going back)
        starts over; a jump too large to be losses (shared.limits.seq_gap) is counted apart."""
        self._count_gap(key, self._last_seq.get(key), seq)
        self._last_seq[key] = seq

    def _count_gap(self, key: str, last: int | None, seq: int) -> None:
        """:meth:`_check_gap`'s counting, after the frame ``last`` (None: the stream's first)."""
        missing, jumped = limits.seq_gap(last, seq)
        if missing:
            self.counters["seq_gaps"] += missing
        if jumped:
            self.counters["seq_jumps"] += 1
            self.report_error("seq_jump", f"seq jumped by more than {limits.MAX_SEQ_GAP} (to {seq}): "
                              "not counted as frames missing", key)

    def _metadata(self, topic: str, sample: zenoh.Sample) -> dict[str, str]:
        """Channel metadata of a bus topic: the Zenoh encoding its first sample had."""
        meta = self._channel_metadata.get(topic)
        if meta is None:
            meta = self._channel_metadata[topic] = {"zenoh_encoding": str(sample.encoding)}
        return meta

    def emit(self, rec: Decoded, log_ns: int, metadata: dict[str, str] | None = None) -> None:
        if self.writer is not None:
            self.writer.put(rec, log_ns, metadata)
        if self.rerun is not None:
            self.rerun.put(rec, log_ns)

    def shutdown(self) -> None:
        # Stop new samples, take what Zenoh already delivered, then let the writers finish.
        try:
            for sub in self.subscribers:
                sub.undeclare()
            if self.liveliness_sub is not None:
                self.liveliness_sub.undeclare()
            drained = 0
            while (n := self.poll()):
                drained += n
            if drained:
                self.log.info("took %d samples still queued at shutdown", drained)
        finally:
            self._finish_outputs()

    def _finish_outputs(self) -> None:
        if self.writer is not None:
            self.writer.finish()
            self.counters["written"] = self.writer.sink.stats.messages
            self.log.info("MCAP: %d messages in %d chunks, %s; %d frames missing upstream (seq gaps)",
                          self.writer.sink.stats.messages, self.writer.sink.stats.chunks,
                          ", ".join(map(str, self.writer.sink.stats.files)), self.counters["seq_gaps"])
            if self.writer.error is not None:
                self.log.error("MCAP writer error: %s", self.writer.error)
        if self.rerun is not None:
            self.rerun.finish()
            self.log.info("Rerun: %d messages logged, %d dropped", self.rerun.logged, self.rerun.dropped)


def block_steps(keys_: Sequence[str], seqs: Sequence[int], stored) -> tuple[list[tuple[str, int | None, int]], dict[str, int]]:
    """A block's frames whose seq is not their stream's previous + 1, as (key, previous seq or
    None, seq), and each key's last seq; ``stored(key)`` gives a key's seq before the block. The
    common step costs a dict lookup, the rest go to shared.limits.seq_gap's counting."""
    odd: list[tuple[str, int | None, int]] = []
    last: dict[str, int] = {}
    for key, seq in zip(keys_, seqs):
        prev = last[key] if key in last else stored(key)
        if prev is None or seq != prev + 1:
            odd.append((key, prev, seq))
        last[key] = seq
    return odd, last


def main(argv: Sequence[str] | None = None) -> int:
    cfg = load_config(RecorderConfig, argv, prog="ares record")
    rec = Recorder(cfg)
    try:
        code = rec.run()
    except OSError as exc:  # e.g. the output directory cannot be created or written
        rec.log.error("cannot record: %s", exc)
        return 1
    if rec.writer is not None and rec.writer.error is not None:
        return 1
    return code
