"""Rewriting an unfinished MCAP file (writer killed mid-chunk) into a complete, indexed one.

The data section is read record by record; every record that is complete (and every chunk whose
CRC matches) is kept, and reading stops at the first truncated or corrupt record — the chunk
being written when the writer died. Schemas, channels, messages and metadata are written anew
with a summary, so any MCAP reader (and ``rerun mcap check``) opens the result.

Usage::

    report = recover("run.mcap", "run.recovered.mcap")
    print(report.messages, report.chunks, report.truncated)
"""

from __future__ import annotations

import io
import struct
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import MAGIC_SIZE, breakup_chunk
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

_RECORD_HEAD = struct.Struct("<BQ")


class RecoverError(ValueError):
    """The input is not an MCAP file at all (no magic / header)."""


@dataclass
class RecoverReport:
    source: str
    output: str
    messages: int = 0
    chunks: int = 0
    complete: bool = False  # the input already had its footer (nothing was lost)
    truncated: bool = False  # reading stopped at an incomplete or corrupt record
    dropped_bytes: int = 0  # bytes after the last good record
    stop_reason: str = ""
    per_topic: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


def _read_records(data: memoryview, report: RecoverReport):
    """Yield (opcode, body) of every complete top-level record after the magic."""
    pos, size = MAGIC_SIZE, len(data)
    while pos < size:
        if pos + _RECORD_HEAD.size > size:
            report.truncated, report.stop_reason = True, "record header cut off"
            break
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        end = pos + _RECORD_HEAD.size + length
        if end > size:
            report.truncated, report.stop_reason = True, f"{_name(opcode)} record cut off"
            break
        yield pos, opcode, data[pos + _RECORD_HEAD.size:end]
        pos = end
        if opcode == Opcode.FOOTER:
            report.complete = True
            return
    report.dropped_bytes = size - pos


def _name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"opcode {opcode:#x}"


def recover(source: str | Path, output: str | Path) -> RecoverReport:
    """Copy every complete chunk's messages (and all schemas, channels, metadata) of ``source`` into ``output``."""
    source, output = Path(source), Path(output)
    if source.resolve() == output.resolve():
        raise RecoverError("output must differ from the input file")
    raw = source.read_bytes()
    if len(raw) < MAGIC_SIZE or raw[:MAGIC_SIZE] != MCAP0_MAGIC:
        raise RecoverError(f"{source}: not an MCAP file (bad or missing magic)")
    report = RecoverReport(str(source), str(output))
    schemas: dict[int, int] = {}  # old id -> new id
    channels: dict[int, int] = {}
    topics: dict[int, str] = {}
    with open(output, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(library="ares-recover")

        def add(rec) -> None:
            if isinstance(rec, Schema):
                if rec.id not in schemas:
                    schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channels:
                    channels[rec.id] = writer.register_channel(
                        rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0), dict(rec.metadata))
                    topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                if rec.channel_id not in channels:
                    return  # its channel was in the lost tail; cannot be described
                writer.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                report.messages += 1
                topic = topics[rec.channel_id]
                report.per_topic[topic] = report.per_topic.get(topic, 0) + 1

        for _pos, opcode, body in _read_records(memoryview(raw), report):
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.CHUNK:
                    inner = breakup_chunk(Chunk.read(stream), validate_crc=True)
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.MESSAGE):
                    cls = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata,
                           Opcode.ATTACHMENT: Attachment}.get(opcode)
                    inner = [cls.read(stream) if cls else Message.read(stream, len(body))]
                else:
                    continue  # indexes, statistics, summary: rebuilt by the writer
            except Exception as exc:  # corrupt record (bad CRC, garbled fields): stop here
                report.truncated, report.stop_reason = True, f"corrupt {_name(opcode)}: {exc}"
                report.dropped_bytes = len(raw) - _pos
                break
            if opcode == Opcode.CHUNK:
                report.chunks += 1
            for rec in inner:
                if isinstance(rec, Metadata):
                    writer.add_metadata(rec.name, dict(rec.metadata))
                elif isinstance(rec, Attachment):
                    writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                else:
                    add(rec)
        writer.finish()
    return report
