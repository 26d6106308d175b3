"""The compiled one-frame path (services.classifier.compiled) takes exactly the frames the Python
path would, gives the same numbers, and the service sends the same bytes with it on or off."""

from __future__ import annotations

import numpy as np
import pytest

from services.classifier.compiled import DECODE, FAST, FOLLOW, GENERAL, CompiledStream, CompiledVocabulary, frame_step
from services.classifier.vocabulary import Vocabulary
from shared import ares, limits
from shared.codec import CodecError, JointState, encode_joint_state
from shared.recognition import tracking_kernels as K
from shared.streams import BatchEncoder, HeaderCache, LayoutMapper, decode_single
from tests.conftest import wait_for
from tests.services.test_classifier_multi import feed, payloads, prims, start, stream, wait_matched  # noqa: F401
from tests.services.test_classifier_one_frame import RawBatches

RNG = np.random.default_rng(31)


@pytest.fixture(scope="module")
def vocab(prims):  # noqa: F811
    return Vocabulary("tracking", prims)


@pytest.fixture(scope="module")
def two_filters(prims):  # noqa: F811
    """The five and the robot's punch (`ares classify --all`, as compose runs it): two recognizers."""
    from shared.primitive import PRIMITIVES_DIR, Primitive

    v = Vocabulary("tracking", [*prims[:2], Primitive.load(PRIMITIVES_DIR / "punch.json"), *prims[2:]])
    assert len(v.recognizers) == 2 and v.primitives[2] == "punch"  # merged back in between the others
    return v


def compiled(vocab: Vocabulary, state: list, cache: HeaderCache, mapper: LayoutMapper) -> CompiledStream:
    batch = BatchEncoder("mocap", "s", "inst", "tracking", vocab.primitives, vocab.adverbs)
    return CompiledVocabulary.of(vocab).stream(state, cache, mapper, batch)


def _frame(seq: int, stamp: float, velocities: bool = False, stream_name: str = "s") -> bytes:
    q = RNG.uniform(-2.0, 2.0, ares.DOF_COUNT)
    v = RNG.uniform(-1.0, 1.0, ares.DOF_COUNT) if velocities else None
    return encode_joint_state(JointState(ares.DOF_NAMES, q, v, stamp=stamp, seq=seq, stream=stream_name),
                              names_inline=False)


def _mutants(good: bytes, off: int) -> list[bytes]:
    """A good frame changed in the ways a bus can deliver: bytes flipped anywhere, values out of
    range or not finite, seq and stamp out of range, cut or padded, another stream's name."""
    out = []
    for _ in range(300):
        b = bytearray(good)
        for _ in range(int(RNG.integers(1, 4))):
            b[int(RNG.integers(0, len(b)))] ^= 1 << int(RNG.integers(0, 8))
        out.append(bytes(b))
    for value in (np.nan, np.inf, -np.inf, 1.5 * limits.MAX_ABS_POSITION, limits.MAX_ABS_POSITION):
        for j in (0, 7, ares.DOF_COUNT - 1):
            b = bytearray(good)
            b[off + 8 * j: off + 8 * j + 8] = np.float64(value).tobytes()
            out.append(bytes(b))
    for seq in (-1, limits.MAX_SEQ, limits.MAX_SEQ + 1, 2**63 - 1):
        b = bytearray(good)
        b[8:16] = int(seq).to_bytes(8, "little", signed=True)
        out.append(bytes(b))
    for stamp in (-1e-9, 0.0, limits.MAX_TIME_S, limits.MAX_TIME_S * 2, np.nan, np.inf):
        b = bytearray(good)
        b[16:24] = np.float64(stamp).tobytes()
        out.append(bytes(b))
    return out + [good[:-8], good + bytes(8), good[:off], b"", _frame(5, 0.05, stream_name="t")]


@pytest.mark.parametrize("velocities", [False, True])
def test_frame_step_decodes_exactly_what_decode_single_decodes(vocab, velocities):
    """Every frame the compiled path decodes (FOLLOW: first frame of a stream, so nothing is stepped)
    has decode_single's seq, stamp and columns bit for bit; every frame decode_single rejects, it
    leaves to the Python path (DECODE)."""
    mapper = LayoutMapper(vocab.dof_names)
    cache = HeaderCache()
    good = _frame(3, 0.03, velocities)
    decode_single(good, mapper, cache)  # the stream's header, as the Python path leaves it
    state = vocab.new_stream()
    fast = compiled(vocab, state, cache, mapper)
    assert fast.ready()
    previous = np.zeros(len(vocab.primitives), dtype=bool)
    counts = {DECODE: 0, FOLLOW: 0}
    for payload in [good, *_mutants(good, fast.off)]:
        outcome, seq, stamp, end = fast.step(payload, None, -np.inf, previous, 1, True)
        assert end == 0
        assert outcome in counts
        counts[outcome] += 1
        try:
            want = decode_single(payload, LayoutMapper(vocab.dof_names), None)
        except CodecError:
            assert outcome == DECODE
            continue
        if outcome == FOLLOW:
            assert (seq, stamp) == want[:2] and type(seq) is int
            np.testing.assert_array_equal(fast.q, want[2])
    assert counts[FOLLOW] > 100 and counts[DECODE] > 30  # both ways taken: the property was tested
    assert state[0].frames == 0  # FOLLOW steps nothing


@pytest.mark.parametrize("which", ["five", "two_filters"])
def test_frame_step_steps_the_filters_as_push_does(request, prims, which):  # noqa: F811
    """Frame after frame, the compiled step's results and the filters' states are push()'s."""
    vocab = request.getfixturevalue("vocab" if which == "five" else "two_filters")
    q, t = stream(prims, order=(0,))
    data = payloads(q, t)
    mapper = LayoutMapper(vocab.dof_names)
    cache = HeaderCache()
    decode_single(data[0], mapper, cache)
    ours, theirs = vocab.new_stream(), vocab.new_stream()
    fast = compiled(vocab, ours, cache, mapper)
    assert fast.ready()
    previous = np.zeros(len(vocab.primitives), dtype=bool)
    reference = BatchEncoder("mocap", "s", "inst", "tracking", vocab.primitives, vocab.adverbs)
    outcomes = []
    last_seq, last_stamp = None, -np.inf
    for i, payload in enumerate(data):
        seq, stamp, frame = decode_single(payload, mapper, None)
        res = vocab.push(theirs, frame, stamp)
        outcome, got_seq, got_stamp, end = fast.step(payload, last_seq, last_stamp, previous, i + 1, True)
        if outcome == FOLLOW:  # the first frame: the service steps it through push
            assert i == 0
            vocab.push(ours, fast.q, got_stamp)
        outcomes.append(outcome)
        assert (got_seq, got_stamp) == (seq, stamp)
        for a, b in zip(ours, theirs):
            np.testing.assert_array_equal(a.sf[0], b.sf[0])
            np.testing.assert_array_equal(a.out[0], b.out[0])
            np.testing.assert_array_equal(a.si[0], b.si[0])
        if outcome in (FAST, GENERAL):
            np.testing.assert_array_equal(fast.head[0], np.minimum(res.probability[0], 1.0))
            np.testing.assert_array_equal(fast.head[1:], np.stack([res.log_likelihood_ratio[0], res.phase[0],
                                                                   res.duration[0]]))
            np.testing.assert_array_equal(fast.combined.decision, res.decision)
            np.testing.assert_array_equal(fast.mixing, res.mixing[0])  # NaN where no estimate, on both sides
            changed = bool((res.decision[0] != previous).any())
            assert outcome == (GENERAL if changed else FAST)
            if outcome == FAST:  # the message: BatchEncoder's of the same results
                (want,) = reference.encode(np.array([seq]), np.array([stamp]), np.array([i + 1]),
                                           np.minimum(res.probability, 1.0), res.log_likelihood_ratio, res.decision,
                                           res.phase, res.mixing, res.duration)  # (1, k) each: one frame
                assert fast.batch.buffer[:end].tobytes() == want
                fast.batch.counter += 1
            else:
                assert end == 0
            previous = res.decision[0].copy()
        last_seq, last_stamp = seq, stamp
    assert outcomes.count(FAST) > 0.8 * len(data) and GENERAL in outcomes


def test_a_kernel_refusal_is_returned_not_hidden(vocab):
    """A state the checks cannot see (time behind the filter's) comes back as the kernel's status."""
    mapper = LayoutMapper(vocab.dof_names)
    cache = HeaderCache()
    good = _frame(1, 1.0)
    decode_single(good, mapper, cache)
    state = vocab.new_stream()
    fast = compiled(vocab, state, cache, mapper)
    assert fast.ready()
    state[0].sf[0][K.S_HAVE_PREV], state[0].sf[0][K.S_T_PREV] = 1.0, 5.0
    outcome, _, _, end = frame_step(good, fast.hdr, fast.off, fast.n, fast.index, 0, 0.5,
                                    np.zeros(len(vocab.primitives), dtype=bool), fast.vocab.fstatic, fast.vocab.istatic,
                                    fast.vocab.offs, fast.fstate, fast.istate, fast.q, fast.x, fast.decision, fast.head,
                                    fast.mixing, fast.batch.buffer, fast.batch.start, 1, 1, fast.sizes, 3, True)
    assert outcome == -1 and end == 0


def _hostile_stream(prims) -> list[bytes]:  # noqa: F811
    """A robot stream a frame at a time with what a real bus brings: a lost frame, a NaN frame, a
    garbled one, a repeated (time going back) one, a frame of another stream's name."""
    q, t = stream(prims)
    data = payloads(q, t)
    nan = bytearray(data[50])
    nan[-8:] = np.float64(np.nan).tobytes()
    garbled = bytearray(data[90])
    garbled[30] ^= 0xFF  # the layout id
    return [*data[:40], *data[41:50], bytes(nan), *data[51:90], bytes(garbled), *data[91:120], data[100],
            *data[120:]]


@pytest.mark.parametrize("which", ["five", "two_filters"])
def test_the_service_sends_the_same_bytes_and_counts_with_the_compiled_path_on_or_off(bus, router, request, prims,  # noqa: F811
                                                                                      which):
    vocab = request.getfixturevalue("vocab" if which == "five" else "two_filters")
    data = _hostile_stream(prims)
    sizes = [1] * 70 + [20] + [1] * (len(data) - 90)
    runs, counters = [], []
    for compiled in (True, False):
        svc, thread = start(router, vocab, instance="same", compiled=compiled)
        try:
            raw = RawBatches(bus, "recognition/mocap/m")
            wait_matched(svc.session, "recognition/mocap/m")
            feed(svc, "mocap/m/joint_states", data, sizes)
            want = len(data) - 2  # the NaN frame and the garbled one are rejected
            assert wait_for(lambda: svc.counters["frames_classified"] == want, timeout=30)
            assert wait_for(lambda: len(raw.items) == svc.counters["batches_published"], timeout=30)
            runs.append(list(raw.items))
            raw.close()
            counters.append(dict(svc.counters))
        finally:
            svc.stop()
            thread.join(15)
    assert runs[0] == runs[1]
    compiled_frames = counters[0].pop("frames_compiled")
    assert counters[1].pop("frames_compiled") == 0
    assert counters[0] == counters[1]
    # missing seqs: the lost frame, the two rejected, and 101–119 after the repeat restarted the stream at 100
    assert counters[0]["dropped"] == 22 and counters[0]["frames_rejected"] == 2 and counters[0]["error.time_backwards"] == 1
    assert compiled_frames > 0.8 * (len(data) - 20)  # most frames took the compiled path
    decisions = b'"decision":[[' + b",".join([b"false"] * len(vocab.primitives)) + b"]]"
    assert sum(decisions not in m for m in runs[0]) > 0  # the stream has decisions that change
