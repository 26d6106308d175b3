"""Joint streams in MCAP files as the recorder writes them (ROS 2 ``sensor_msgs/msg/JointState`` on
the topic of the key, e.g. ``robot/ares/joint_states``; recordings made before issue 14 hold
``JointStateRecord`` JSON there, read too): read back with the official ``mcap`` reader, and
written through the recorder's own decoder and sink (for recordings made without the bus).

Usage::

    times, q, seqs = read_joint_states("recordings/run.mcap", "robot/ares/joint_states")  # q: (T, 132) rad
    write_joint_states("copy.mcap", times, q, topic="robot/ares/joint_states")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader

from shared import ares, ros2
from shared.codec import CodecError, JointState, decode_message, encode_joint_state
from shared.messages import JointStateRecord


class RecordingError(ValueError):
    """A recording that cannot be read as a joint stream; the message names the file and why."""


def read_joint_states(path: str | Path, topic: str = "robot/ares/joint_states") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps (T,) s, positions (T, 132) in :data:`shared.ares.DOF_NAMES` order and seqs (T,) of the
    joint states recorded on ``topic``, in log order."""
    path = Path(path)
    times: list[float] = []
    rows: list[np.ndarray] = []
    seqs: list[int] = []
    topics: set[str] = set()
    columns: dict[tuple[str, ...], np.ndarray] = {}
    try:
        with path.open("rb") as fh:
            for schema, channel, message in make_reader(fh).iter_messages():
                topics.add(channel.topic)
                if channel.topic != topic:
                    continue
                try:
                    stamp, names, positions, seq = _frame(schema.name if schema else "", message)
                except (CodecError, ValueError) as exc:
                    raise RecordingError(f"{path}: message {message.sequence} on {topic}: {exc}") from None
                cols = columns.get(names)
                if cols is None:
                    missing = [d for d in ares.DOF_NAMES if d not in set(names)]
                    if missing:
                        raise RecordingError(f"{path}: {topic} lacks the Ares DOFs {missing[:5]}")
                    where = {n: i for i, n in enumerate(names)}
                    cols = columns[names] = np.array([where[d] for d in ares.DOF_NAMES], dtype=np.intp)
                if positions.shape != (len(names),):
                    raise RecordingError(f"{path}: message {message.sequence}: {len(names)} names, "
                                         f"{positions.size} positions")
                times.append(stamp)
                rows.append(positions[cols])
                seqs.append(seq)
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except (McapError, OSError, ValueError) as exc:
        if isinstance(exc, RecordingError):
            raise
        raise RecordingError(f"{path}: not a readable MCAP file: {exc}") from None
    if not rows:
        raise RecordingError(f"{path}: no joint states on {topic!r} (topics: {', '.join(sorted(topics)) or 'none'})")
    return np.array(times), np.stack(rows), np.array(seqs, dtype=np.int64)


def _frame(schema: str, message) -> tuple[float, tuple[str, ...], np.ndarray, int]:
    """(stamp, names, positions, seq) of one recorded joint-state message of either format."""
    if schema == ros2.JOINT_STATE:
        stamp, names, positions, _ = ros2.decode_joint_state(message.data)
        return stamp, names, positions, message.sequence
    record = decode_message(JointStateRecord, message.data)
    return record.stamp, tuple(record.names), np.asarray(record.positions, dtype=np.float64), record.seq


def write_joint_states(path: str | Path, times: np.ndarray, q: np.ndarray, topic: str = "robot/ares/joint_states",
                       stream: str = "ares") -> Path:
    """Write frames (T, 132) at stamps (T,) as the recorder would have recorded them on ``topic``."""
    from shared.recording.mcap_sink import McapSink
    from shared.recording.topics import Decoder

    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != len(ares.DOF_NAMES) or len(times) != q.shape[0]:
        raise ValueError(f"need times (T,) and q (T, {len(ares.DOF_NAMES)}), got {np.shape(times)} and {q.shape}")
    decoder = Decoder()
    sink = McapSink(Path(path))
    try:
        for k, (t, row) in enumerate(zip(times, q)):
            payload = encode_joint_state(JointState(ares.DOF_NAMES, row, stamp=float(t), seq=k, stream=stream),
                                         names_inline=k == 0)
            rec = decoder.decode(topic, payload, 0)
            if rec.error is not None:
                raise ValueError(f"frame {k}: {rec.error}: {rec.detail}")
            sink.write(rec.topic, rec.schema, rec.data, log_ns=rec.publish_ns, publish_ns=rec.publish_ns,
                       sequence=rec.sequence)
    finally:
        sink.close()
    return Path(path)
