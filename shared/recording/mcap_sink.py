"""Writing recorded messages into MCAP: one channel per topic, a JSON Schema per message type,
zstd chunks bounded in size *and* time, optional rotation by size or duration, a metadata record.

Crash safety: every finished chunk goes straight to the OS (no Python-side buffer), so a SIGKILL
loses at most the chunk being filled (≤ ``chunk_bytes`` and ≤ ``chunk_seconds`` of data); the
rest is readable after ``ares recover``. :meth:`McapSink.close` (SIGTERM path) writes everything.

Usage::

    sink = McapSink("run.mcap", metadata={"config": "..."})
    sink.write("robot/ares/events", "ControllerEvent", data, log_ns=time.time_ns(), publish_ns=t_ns)
    sink.tick()        # now and then: closes a chunk older than chunk_seconds, rotates files
    sink.close()

:class:`McapWriterThread` owns a sink in its own thread (zstd releases the GIL, so compression
overlaps the producer's decoding): ``put()`` from the producer, ``finish()`` to drain and close.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import struct
from array import array

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.records import Opcode
from mcap.writer import CompressionType, Writer

from shared.recording.records import mcap_schema
from shared.recording.topics import Decoded, JointBlock

log = logging.getLogger(__name__)

COMPRESSION = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}
# Bytes a Message record adds to its payload (opcode, length, channel id, sequence, two times).
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # the MCAP Message record before its data (spec: Message, op 0x05)


class _MessageIndex:
    """A chunk's MCAP Message Index for one channel, kept as a flat array of (log time, offset)
    pairs and written in one piece (mcap's own writes two packed integers per message: ~6 µs)."""

    __slots__ = ("channel_id", "entries")

    def __init__(self, channel_id: int) -> None:
        self.channel_id = channel_id
        self.entries = array("Q")

    def write(self, stream: RecordBuilder) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.entries) * 8)
        stream.write(self.entries.tobytes())
        stream.finish_record()


class _ChunkBuilder:
    """Drop-in for mcap's ChunkBuilder (the attributes mcap 1.6's Writer reads) that takes Message
    records already serialized: one ``struct.pack`` per message, or one numpy block for a run of
    joint frames, instead of six calls through mcap's RecordBuilder (~25 µs a message here)."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.count = 0  # bytes in the chunk so far (mcap reads it as a property of its builder)
        self.message_indices: dict[int, _MessageIndex] = {}
        self.message_start_time = 0
        self.message_end_time = 0
        self.num_messages = 0

    def _record(self, write) -> None:
        builder = RecordBuilder()
        write(builder)
        data = builder.end()
        self.parts.append(data)
        self.count += len(data)

    def add_schema(self, schema) -> None:
        self._record(schema.write)

    def add_channel(self, channel) -> None:
        self._record(channel.write)

    def _index(self, channel_id: int) -> _MessageIndex:
        index = self.message_indices.get(channel_id)
        if index is None:
            index = self.message_indices[channel_id] = _MessageIndex(channel_id)
        return index

    def _times(self, first: int, last: int, n: int) -> None:
        if self.num_messages == 0:
            self.message_start_time, self.message_end_time = first, last
        else:
            self.message_start_time = min(self.message_start_time, first)
            self.message_end_time = max(self.message_end_time, last)
        self.num_messages += n

    def add(self, channel_id: int, sequence: int, log_time: int, publish_time: int, data: bytes) -> None:
        self._index(channel_id).entries.extend((log_time, self.count))
        self._times(log_time, log_time, 1)
        head = _MESSAGE_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        self.parts.append(head)
        self.parts.append(data)
        self.count += len(head) + len(data)

    def add_rows(self, channel_ids: np.ndarray, sequences: np.ndarray, log_times: np.ndarray,
                 publish_times: np.ndarray, rows: np.ndarray) -> None:
        """k messages whose data are the k rows of ``rows`` (uint8, equal lengths), message i on
        channel ``channel_ids[i]``: serialized as one numpy array."""
        k, width = rows.shape
        records = np.empty((k, _MESSAGE_HEAD.size + width), np.uint8)
        records[:, 0] = Opcode.MESSAGE
        records[:, 1:9] = np.frombuffer(struct.pack("<Q", 22 + width), np.uint8)
        records[:, 9:11] = channel_ids.astype("<u2").view(np.uint8).reshape(k, 2)
        records[:, 11:15] = sequences.astype("<u4").view(np.uint8).reshape(k, 4)
        records[:, 15:23] = log_times.astype("<u8").view(np.uint8).reshape(k, 8)
        records[:, 23:31] = publish_times.astype("<u8").view(np.uint8).reshape(k, 8)
        records[:, 31:] = rows
        pairs = np.empty((k, 2), "<u8")
        pairs[:, 0] = log_times
        pairs[:, 1] = self.count + np.arange(k, dtype=np.uint64) * np.uint64(records.shape[1])
        for cid in np.unique(channel_ids).tolist():
            self._index(cid).entries.frombytes(pairs[channel_ids == cid].tobytes())
        self._times(int(log_times.min()), int(log_times.max()), k)
        data = records.tobytes()
        self.parts.append(data)
        self.count += len(data)

    def end(self) -> bytes:
        data = b"".join(self.parts)
        self.parts = []
        self.count = 0
        return data

    def reset(self) -> None:
        self.parts = []
        self.count = 0
        self.message_indices.clear()
        self.message_start_time = self.message_end_time = 0
        self.num_messages = 0


class _DirectFile:
    """A write-only file without a userspace buffer: mcap's Writer writes each finished chunk
    (plus its indexes) in one call, which lands in the OS page cache immediately and so survives
    the process being killed. (A RawIOBase would be wrapped in a BufferedWriter by mcap.)"""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


@dataclass
class SinkStats:
    messages: int = 0
    chunks: int = 0
    files: list[Path] = field(default_factory=list)
    per_topic: dict[str, int] = field(default_factory=dict)


class McapSink:
    """An MCAP file (or a rotating series of them) that messages are appended to."""

    def __init__(self, path: str | Path, *, chunk_bytes: int = 1 << 20, chunk_seconds: float = 1.0,
                 rotate_bytes: int = 0, rotate_seconds: float = 0.0, compression: str = "zstd",
                 metadata: dict[str, str] | None = None, profile: str = "",
                 clock: Callable[[], float] = time.monotonic) -> None:
        if chunk_bytes <= 0 or chunk_seconds <= 0:
            raise ValueError("chunk_bytes and chunk_seconds must be > 0")
        if compression not in COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(COMPRESSION)}, got {compression!r}")
        self.base = Path(path)
        self.chunk_bytes = chunk_bytes
        self.chunk_seconds = chunk_seconds
        self.rotate_bytes = rotate_bytes
        self.rotate_seconds = rotate_seconds
        self.compression = compression
        self.metadata = dict(metadata or {})
        self.profile = profile
        self.stats = SinkStats()
        self._clock = clock
        self._part = -1
        self._file: _DirectFile | None = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._latched: dict[tuple[str, str], tuple[bytes, int, int, int, dict[str, str] | None]] = {}
        self._pending_bytes = 0
        self._pending_since = 0.0
        self._part_messages = 0
        self._opened_at = 0.0
        self._open_next()

    # ------------------------------------------------------------------ files
    def part_path(self, part: int) -> Path:
        """``run.mcap``, then ``run-001.mcap``, ``run-002.mcap``, ... when rotating."""
        if part == 0:
            return self.base
        return self.base.with_name(f"{self.base.stem}-{part:03d}{self.base.suffix or '.mcap'}")

    @property
    def path(self) -> Path:
        return self.part_path(self._part)

    def _open_next(self) -> None:
        self._part += 1
        path = self.path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _DirectFile(path)
        # Chunks are closed by this class (size and time bounds), so the writer's own size
        # trigger is set out of the way.
        self._writer = Writer(self._file, chunk_size=1 << 62, compression=COMPRESSION[self.compression])
        # Messages go into the chunk through our own builder (serialized in one pack, or a numpy
        # block per run of joint frames); the Writer still does schemas, channels, chunk records,
        # compression, indexes and the summary. mcap is pinned (constraints.txt) and the tests
        # read every file back with mcap's reader and `rerun mcap check`.
        self._chunk = _ChunkBuilder()
        self._writer._Writer__chunk_builder = self._chunk
        self._statistics = self._writer._Writer__statistics
        self._writer.start(profile=self.profile, library="ares-recorder")
        self._writer.add_metadata("ares.recorder", {**self.metadata, "part": str(self._part)})
        self._schemas.clear()
        self._channels.clear()
        self._pending_bytes = 0
        self._part_messages = 0
        self._opened_at = self._clock()
        self.stats.files.append(path)
        log.info("recording into %s", path)
        for (topic, schema), (data, log_ns, publish_ns, sequence, metadata) in self._latched.items():
            self.write(topic, schema, data, log_ns=log_ns, publish_ns=publish_ns, sequence=sequence, metadata=metadata)

    def _finish_file(self) -> None:
        assert self._writer is not None and self._file is not None
        self._end_chunk()
        self._writer.finish()
        self._file.fsync()
        self._file.close()
        self._writer = self._file = None

    def rotate(self) -> None:
        self._finish_file()
        self._open_next()

    # ------------------------------------------------------------------ writing
    def _channel(self, topic: str, schema: str, metadata: dict[str, str] | None = None) -> int:
        key = (topic, schema)
        cid = self._channels.get(key)
        if cid is None:
            form = mcap_schema(schema)
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._schemas[schema] = self._writer.register_schema(schema, form.encoding, form.data)
            cid = self._channels[key] = self._writer.register_channel(topic, form.message_encoding, sid, metadata or {})
        return cid

    def write(self, topic: str, schema: str, data: bytes, *, log_ns: int, publish_ns: int, sequence: int = 0,
              latched: bool = False, metadata: dict[str, str] | None = None) -> None:
        """Append one message (``data`` of record type ``schema``) to the current chunk. A ``latched``
        message is also written again at the start of every file this sink rotates to (e.g. a
        figure's scene, which later messages only move). ``metadata`` goes on the topic's channel
        when this message creates it."""
        if self._writer is None:
            raise RuntimeError("McapSink is closed")
        if latched:
            self._latched[(topic, schema)] = (data, log_ns, publish_ns, sequence, metadata)
        cid = self._channel(topic, schema, metadata)
        if self._pending_bytes == 0:
            self._pending_since = self._clock()
        self._chunk.add(cid, sequence, log_ns, publish_ns, data)
        self._count(topic, cid, 1, log_ns, log_ns)
        self._pending_bytes += len(data) + _MESSAGE_OVERHEAD
        self._after_append()

    def write_rows(self, topics: list[str], schema: str, rows: np.ndarray, *, log_ns: np.ndarray,
                   publish_ns: np.ndarray, sequences: np.ndarray,
                   metadata: dict[str, dict[str, str]] | None = None) -> None:
        """Append len(rows) messages of one schema whose data are the rows of ``rows`` (uint8, one
        message each, on ``topics[i]``), e.g. the joint frames of a poll; split at chunk boundaries
        like single writes. ``metadata``: per topic, for the channels this creates."""
        metadata = metadata or {}
        if self._writer is None:
            raise RuntimeError("McapSink is closed")
        width = rows.shape[1] + _MESSAGE_OVERHEAD
        start = 0
        while start < len(rows):
            if self._pending_bytes == 0:
                self._pending_since = self._clock()
            room = max(1, -(-(self.chunk_bytes - self._pending_bytes) // width))
            end = min(len(rows), start + room)
            part = topics[start:end]
            cids = np.fromiter((self._channel(t, schema, metadata.get(t)) for t in part), np.int64, end - start)  # again after a rotation
            logs = log_ns[start:end]
            self._chunk.add_rows(cids, sequences[start:end], logs, publish_ns[start:end], rows[start:end])
            self._count_rows(part, cids, int(logs.min()), int(logs.max()))
            self._pending_bytes += width * (end - start)
            self._after_append()
            start = end

    def _count_rows(self, topics: list[str], cids: np.ndarray, first_ns: int, last_ns: int) -> None:
        self._count_times(first_ns, last_ns)
        st = self._statistics
        for cid, n in zip(*(a.tolist() for a in np.unique(cids, return_counts=True))):
            st.channel_message_counts[cid] += n
        st.message_count += len(topics)
        self.stats.messages += len(topics)
        self._part_messages += len(topics)
        per_topic = self.stats.per_topic
        for topic in topics:
            per_topic[topic] = per_topic.get(topic, 0) + 1

    def _count_times(self, first_ns: int, last_ns: int) -> None:
        st = self._statistics
        if st.message_count == 0:
            st.message_start_time, st.message_end_time = first_ns, last_ns
        else:
            st.message_start_time = min(st.message_start_time, first_ns)
            st.message_end_time = max(st.message_end_time, last_ns)

    def _count(self, topic: str, cid: int, n: int, first_ns: int, last_ns: int) -> None:
        """What mcap's Writer.add_message records in its Statistics, for ``n`` messages."""
        self._count_times(first_ns, last_ns)
        st = self._statistics
        st.channel_message_counts[cid] += n
        st.message_count += n
        self.stats.messages += n
        self._part_messages += n
        self.stats.per_topic[topic] = self.stats.per_topic.get(topic, 0) + n

    def _after_append(self) -> None:
        if self._pending_bytes >= self.chunk_bytes:
            self._end_chunk()
            if self.rotate_bytes and self._file.tell() >= self.rotate_bytes:
                self.rotate()

    def _end_chunk(self) -> None:
        if self._pending_bytes:
            self._writer.flush()  # compresses the chunk and writes it with its message indexes
            self._pending_bytes = 0
            self.stats.chunks += 1

    def tick(self) -> None:
        """Close a chunk that has been open for ``chunk_seconds``; rotate on duration. Call often."""
        if self._writer is None:
            return
        now = self._clock()
        if self._pending_bytes and now - self._pending_since >= self.chunk_seconds:
            self._end_chunk()
        if self.rotate_seconds and self._part_messages and now - self._opened_at >= self.rotate_seconds:
            self.rotate()

    @property
    def bytes_written(self) -> int:
        return self._file.tell() if self._file else 0

    def close(self) -> None:
        """Write the last chunk and the summary; the file is complete and indexed."""
        if self._writer is not None:
            self._finish_file()


class McapWriterThread(threading.Thread):
    """Owns the McapSink: appends what the main thread decoded, closes chunks on time, finishes on stop."""

    def __init__(self, sink: McapSink) -> None:
        super().__init__(name="mcap-writer", daemon=True)
        self.sink = sink
        self.queue: deque[tuple[Decoded | JointBlock, object, dict[str, str] | None]] = deque()
        self.wake = threading.Event()
        self.stopping = threading.Event()
        self.error: BaseException | None = None
        # messages queued and written: each counter has one writer thread, so their difference is
        # exact without a lock (what the memory bound counts; a block is many messages)
        self.queued = 0
        self.done = 0

    @property
    def pending(self) -> int:
        """Messages waiting to be written."""
        return self.queued - self.done

    def put(self, rec: Decoded, log_ns: int, metadata: dict[str, str] | None = None) -> None:
        """Queue a record (and its ``extra``); ``metadata`` is for its channel, used when it creates one."""
        self.queue.append((rec, log_ns, metadata))
        self.queued += 1

    def put_block(self, block: JointBlock, log_ns: np.ndarray, metadata: dict[str, dict[str, str]] | None = None) -> None:
        """Queue a block of joint frames (``log_ns`` one per frame)."""
        self.queue.append((block, log_ns, metadata))
        self.queued += len(block)

    def run(self) -> None:
        q, sink = self.queue, self.sink
        try:
            while True:
                while q:
                    rec, log_ns, metadata = q.popleft()
                    if isinstance(rec, JointBlock):
                        sink.write_rows(rec.keys, rec.schema, rec.rows, log_ns=log_ns, publish_ns=rec.publish_ns,
                                        sequences=rec.sequences, metadata=metadata)
                        self.done += len(rec)
                        continue
                    sink.write(rec.topic, rec.schema, rec.data, log_ns=log_ns, publish_ns=rec.publish_ns,
                               sequence=rec.sequence, latched=rec.latched, metadata=metadata)
                    for extra in rec.extra:
                        sink.write(extra.topic, extra.schema, extra.data, log_ns=log_ns, publish_ns=extra.publish_ns,
                                   sequence=extra.sequence, latched=extra.latched)
                    self.done += 1
                sink.tick()
                if self.stopping.is_set() and not q:
                    break
                self.wake.wait(0.01)
                self.wake.clear()
        except BaseException as exc:  # disk full, permission lost: surfaced by the service
            self.error = exc
        finally:
            try:
                sink.close()
            except BaseException as exc:
                self.error = self.error or exc

    def finish(self, timeout: float = 60.0) -> None:
        self.stopping.set()
        self.wake.set()
        self.join(timeout)
