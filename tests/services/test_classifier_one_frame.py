"""The classifier's one-frame fast path (the 1 kHz latency path) gives the same bytes as the general path.

The compiled one-frame path (services.classifier.compiled) writes a frame's combined message
itself, and ``decode_single`` reuses a stream's parsed header (``HeaderCache``); both must be
indistinguishable from the paths they shortcut.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import zenoh

from shared import ares
from shared.codec import CodecError, JointState, encode_joint_state
from shared.streams import BatchEncoder, HeaderCache, LayoutMapper, decode_single, error_code
from tests.conftest import wait_for
from tests.services.test_classifier_multi import feed, payloads, prims, start, stream, wait_matched  # noqa: F401

RNG = np.random.default_rng(12)


@pytest.mark.parametrize("adverbs", [None, (3, 3, 3), (2, 3, 1)])
@pytest.mark.parametrize("estimates", ["mixing", "duration_only"])
def test_encode_nulls_exactly_the_estimates_that_are_not_finite(adverbs, estimates):
    import json

    T, k, smax = 9, 3, 3
    enc = BatchEncoder("mocap", "s", "inst", "tracking", ("jab", "hook", "elbow"), adverbs)
    mixing = RNG.normal(0, 1, (T, k, smax))
    mixing[RNG.uniform(0, 1, mixing.shape) < 0.2] = np.nan
    mixing[2] = np.nan  # a frame without any estimate
    duration = RNG.uniform(0.2, 2, (T, k))
    duration[RNG.uniform(0, 1, duration.shape) < 0.2] = np.nan
    zeros = np.zeros((T, k))
    mix = mixing if estimates == "mixing" else None
    (msg,) = enc.encode(np.arange(T), np.arange(T) * 0.01, np.arange(1, T + 1), zeros, zeros, zeros > 0, zeros, mix,
                        duration)
    body = json.loads(msg)
    sizes = adverbs or (smax,) * k
    for i in range(T):
        for j in range(k):
            d = duration[i, j]
            if mix is None:
                assert body["duration_s"][i][j] == (float(d) if np.isfinite(d) else None)
                continue
            row = mixing[i, j, :sizes[j]]
            ok = bool(np.isfinite(row).all() and np.isfinite(d))
            assert body["mixing"][i][j] == (row.tolist() if ok else None)
            assert body["duration_s"][i][j] == (float(d) if ok else None)


def _verdict(payload: bytes, mapper: LayoutMapper, cache: HeaderCache | None):
    try:
        seq, stamp, q = decode_single(payload, mapper, cache)
        return seq, stamp, q.tolist()
    except CodecError as exc:
        return error_code(exc), str(exc)


def test_a_stream_header_cache_decodes_and_rejects_like_parsing_every_header():
    dofs = [ares.DOF_NAMES[i] for i in (3, 40, 90)]  # in both layouts below

    def frame(seq: int, stream: str = "s", names=ares.DOF_NAMES, inline: bool = False) -> bytes:
        js = JointState(tuple(names), RNG.uniform(-2, 2, len(names)), stamp=seq * 0.01, seq=seq, stream=stream)
        return encode_joint_state(js, names_inline=inline)

    good = [frame(i) for i in range(4)]
    nan = bytearray(frame(4))
    nan[-8:] = np.float64(np.nan).tobytes()
    version = bytearray(frame(5))
    version[2] ^= 0x7F  # a header byte the cache compares: parsed (and rejected) again
    frame_no = bytearray(frame(6))
    frame_no[32:40] = (123).to_bytes(8, "little")  # the frame counter: not layout, same header
    fewer = tuple(ares.DOF_NAMES[:100])
    other_layout = frame(8, names=fewer, inline=True)  # registers its names, then by id:
    payloads_ = [*good, bytes(nan), bytes(version), bytes(frame_no), frame(7, stream="t"), other_layout,
                 frame(9, names=fewer), good[0][:-8], b"x" * 60, frame(10), frame(11, stream="t")]
    cache = HeaderCache()
    plain, cached = LayoutMapper(dofs), LayoutMapper(dofs)
    got = [_verdict(p, cached, cache) for p in payloads_]
    want = [_verdict(p, plain, None) for p in payloads_]
    assert got == want
    assert [g[0] if isinstance(g[0], str) else "ok" for g in got] == [
        "ok", "ok", "ok", "ok", "nan", "decode", "ok", "ok", "ok", "ok", "wrong_width", "decode", "ok", "ok"]


class RawBatches:
    """The combined messages' bytes on a key, in arrival order."""

    def __init__(self, bus: zenoh.Session, key: str) -> None:
        self.items: list[bytes] = []
        self._lock = threading.Lock()
        self._sub = bus.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.items.append(sample.payload.to_bytes())

    def close(self) -> None:
        self._sub.undeclare()


def test_one_frame_path_sends_the_bytes_of_the_general_path(bus, router, prims):  # noqa: F811
    """The same stream, a frame at a time (with a block in between), through the service twice: once
    with a per-primitive subscriber (every frame takes the general path), once without (the fast
    path, but where a decision changes): the combined messages are byte for byte the same."""
    from services.classifier.vocabulary import Vocabulary

    vocab = Vocabulary("tracking", prims)
    q, t = stream(prims)
    data = payloads(q, t)
    sizes = [1] * 60 + [20] + [1] * (len(data) - 80)
    runs = []
    for per_primitive in (True, False):
        svc, thread = start(router, vocab, instance="one")
        try:
            raw = RawBatches(bus, "recognition/mocap/m")
            extra = bus.declare_subscriber("recognition/mocap/m/jab", lambda s: None) if per_primitive else None
            wait_matched(svc.session, "recognition/mocap/m")
            if per_primitive:
                wait_matched(svc.session, "recognition/mocap/m/jab")
            feed(svc, "mocap/m/joint_states", data, sizes)
            assert wait_for(lambda: len(raw.items) == len(sizes), timeout=30)
            runs.append(list(raw.items))
            raw.close()
            if extra is not None:
                extra.undeclare()
            assert svc.counters["results_published.jab"] == (len(data) if per_primitive else 0)
        finally:
            svc.stop()
            thread.join(15)
    assert runs[0] == runs[1]
    decisions = b'"decision":[[false,false,false,false,false]]'
    assert sum(decisions not in m for m in runs[1]) > 0  # the stream has decisions that change
