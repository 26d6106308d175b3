"""shared.streams: the classifier service's decoding and per-stream bookkeeping (no bus needed)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shared import ares
from shared.codec import (CodecError, JointState, LayoutRegistry, decode_joint_state, decode_message, encode_joint_state,
                          frame_offsets)
from shared import limits
from shared.messages import DecisionEvent, RecognitionBatch, RecognitionResult
from shared.streams import (BatchEncoder, HeaderCache, LayoutMapper, ResultEncoder, StreamState, StreamTable, advance, decode_block, decode_single,
                            error_code, split_segments)

DOFS = ["r_shoulder_x", "r_shoulder_y", "r_elbow_y", "spine_16_z"]
RNG = np.random.default_rng(7)


def frame(seq: int, stamp: float | None = None, names=ares.DOF_NAMES, inline: bool = False, **kw) -> tuple[bytes, np.ndarray]:
    q = RNG.uniform(-2, 2, len(names))
    js = JointState(tuple(names), q, stamp=seq * 0.01 if stamp is None else stamp, seq=seq, stream="s", **kw)
    return encode_joint_state(js, names_inline=inline), q


def cols(q: np.ndarray, names=ares.DOF_NAMES) -> np.ndarray:
    return q[[list(names).index(d) for d in DOFS]]


def test_block_and_single_paths_decode_the_same_columns_in_order():
    mapper = LayoutMapper(DOFS)
    frames = [frame(i, inline=(i == 3)) for i in range(12)]  # one frame with names inline mid-block
    block = decode_block([p for p, _ in frames], mapper)
    assert block.bad == [] and len(block) == 12
    np.testing.assert_array_equal(block.seq, np.arange(12))
    np.testing.assert_allclose(block.stamp, np.arange(12) * 0.01)
    expected = np.stack([cols(q) for _, q in frames])
    np.testing.assert_array_equal(block.positions, expected)
    for (p, q) in frames:
        seq, stamp, got = decode_single(p, mapper)
        np.testing.assert_array_equal(got, cols(q))


def test_bad_frames_are_rejected_with_specific_codes_and_good_ones_kept():
    reg = LayoutRegistry()
    reg.register(ares.DOF_NAMES)
    mapper = LayoutMapper(DOFS, registry=reg)
    good0, q0 = frame(0)
    good1, q1 = frame(1)
    nan_p, _ = frame(2)
    nan_bytes = bytearray(nan_p)
    nan_bytes[-8:] = np.float64(np.nan).tobytes()  # last joint NaN
    other = tuple(f"other_{i}" for i in range(5))
    unknown, _ = frame(3, names=other)  # names never announced to this registry
    missing, _ = frame(4, names=other, inline=True)  # announced, but lacks the DOFs
    short = good1[:-8]
    payloads = [good0, b"garbage!" * 3, bytes(nan_bytes), short, unknown, missing, good1]
    block = decode_block(payloads, mapper)
    assert [b.code for b in block.bad] == ["decode", "nan", "wrong_width", "unknown_layout", "missing_joints"]
    assert len(block) == 2
    np.testing.assert_array_equal(block.positions, np.stack([cols(q0), cols(q1)]))
    # the per-frame path gives the same verdicts (fresh registry: the inline names above registered `other`)
    reg = LayoutRegistry()
    reg.register(ares.DOF_NAMES)
    mapper = LayoutMapper(DOFS, registry=reg)
    codes = []
    for p in payloads:
        try:
            decode_single(p, mapper)
            codes.append("ok")
        except CodecError as exc:
            codes.append(error_code(exc))
    assert codes == ["ok", "decode", "nan", "wrong_width", "unknown_layout", "missing_joints", "ok"]


def test_a_run_of_identical_bad_frames_folds_into_one_entry():
    mapper = LayoutMapper(DOFS)
    bad = bytearray(frame(0)[0])
    bad[-8:] = np.float64(np.inf).tobytes()
    block = decode_block([bytes(bad)] * 5 + [frame(5)[0]], mapper)
    assert [(b.code, b.count) for b in block.bad] == [("nan", 5)] and len(block) == 1


def test_segments_split_where_time_goes_back_and_gaps_are_counted():
    state = StreamState("robot", "ares", last_seq=9, last_stamp=0.09)
    seq = np.array([10, 11, 14, 15, 0, 1, 3])
    stamp = np.array([0.10, 0.11, 0.14, 0.15, 0.0, 0.01, 0.03])
    segments, missing = split_segments(state, seq, stamp)
    assert [(s.start, s.stop, s.reset) for s in segments] == [(0, 4, False), (4, 7, True)]
    assert missing == 2 + 1  # 12, 13 and 2; no gap counted across the restart
    # the scalar twin agrees frame by frame
    st = StreamState("robot", "ares", last_seq=9, last_stamp=0.09)
    total, resets = 0, []
    for i, (s, t) in enumerate(zip(seq.tolist(), stamp.tolist())):
        m, back = advance(st, s, t)
        total += m
        if back:
            resets.append(i)
        st.last_seq, st.last_stamp = s, t
    assert total == missing and resets == [4]


def test_first_block_of_a_stream_resets_nothing_and_counts_no_gap():
    state = StreamState("robot", "ares")
    segments, missing = split_segments(state, np.array([100, 101]), np.array([5.0, 5.01]))
    assert missing == 0 and [(s.start, s.stop, s.reset) for s in segments] == [(0, 2, False)]


@pytest.mark.parametrize("values", [(0, 0.0, 0.0, -1234.5, False, 0.0, 1), (2**40, 1e-9, 1.0, 3.25e-7, True, 1.0, 99),
                                    (7, 12.345678901234567, 0.999999999999, 117.81899274844534, True, 0.50390625, 2)])
def test_result_encoder_is_the_pydantic_model(values):
    seq, stamp, p, llr, d, phase, frames = values
    enc = ResultEncoder("mocap", "cmu_02_05", "jab", 2)
    got = decode_message(RecognitionResult, enc.result(seq, stamp, p, llr, d, phase, frames))
    want = RecognitionResult(source="mocap", stream="cmu_02_05", primitive="jab", seq=seq, stamp=stamp, probability=p,
                             log_likelihood_ratio=llr, decision=d, phase=phase, n=2, frames=frames)
    assert got == want
    ev = decode_message(DecisionEvent, enc.event(seq, stamp, d, p))
    assert ev == DecisionEvent(source="mocap", stream="cmu_02_05", primitive="jab", seq=seq, stamp=stamp, decision=d,
                               probability=p)


def test_result_encoder_with_estimates_is_the_pydantic_model():
    enc = ResultEncoder("robot", "ares", "hook", 2)
    for mixing, duration in (([0.25, -1.5e-7, 3.0], 0.41), (None, None)):
        got = decode_message(RecognitionResult, enc.result_estimates(5, 0.05, 0.75, 2.5, True, 0.3, 6, mixing, duration))
        assert got == RecognitionResult(source="robot", stream="ares", primitive="hook", seq=5, stamp=0.05,
                                        probability=0.75, log_likelihood_ratio=2.5, decision=True, phase=0.3, n=2,
                                        frames=6, mixing=mixing, duration_s=duration)


def _batch_arrays(T: int, k: int, S: int = 3, seed: int = 3):
    rng = np.random.default_rng(seed)
    prob = rng.uniform(0, 1, (T, k))
    prob[0, 0], prob[-1, -1] = 0.0, 1.0
    mixing = rng.normal(0, 1, (T, k, S))
    mixing[rng.uniform(size=(T, k)) < 0.4] = np.nan  # improbable primitives: no estimate
    duration = rng.uniform(0.2, 0.9, (T, k))
    duration[np.isnan(mixing[:, :, 0])] = np.nan
    return dict(seq=np.arange(10, 10 + T, dtype=np.int64), stamp=np.arange(T) * 0.01 + 1e-9,
                frames=np.arange(1, T + 1), probability=prob, log_likelihood_ratio=rng.normal(0, 30, (T, k)),
                decision=prob > 0.5, phase=rng.uniform(0, 1, (T, k)), mixing=mixing, duration=duration)


def test_batch_encoder_is_the_pydantic_model_and_numbers_its_messages():
    prims = ["jab", "hook", "elbow"]
    enc = BatchEncoder("robot", "ares", "host-1", "tracking", prims, adverbs=[3, 3, 3])
    a = _batch_arrays(7, 3)
    (payload,) = enc.encode(**a)
    got = decode_message(RecognitionBatch, payload)
    mix = [[None if np.isnan(a["mixing"][i, j, 0]) else a["mixing"][i, j].tolist() for j in range(3)] for i in range(7)]
    dur = [[None if np.isnan(a["duration"][i, j]) else float(a["duration"][i, j]) for j in range(3)] for i in range(7)]
    want = RecognitionBatch(source="robot", stream="ares", instance="host-1", model="tracking", primitives=prims,
                            counter=1, seq=a["seq"].tolist(), stamp=a["stamp"].tolist(), frames=a["frames"].tolist(),
                            probability=a["probability"].tolist(), log_likelihood_ratio=a["log_likelihood_ratio"].tolist(),
                            decision=a["decision"].tolist(), phase=a["phase"].tolist(), mixing=mix, duration_s=dur)
    assert got == want
    assert got.result(2, "hook", n=2) == RecognitionResult(
        source="robot", stream="ares", primitive="hook", seq=12, stamp=a["stamp"][2], probability=a["probability"][2, 1],
        log_likelihood_ratio=a["log_likelihood_ratio"][2, 1], decision=bool(a["decision"][2, 1]),
        phase=a["phase"][2, 1], n=2, frames=3, mixing=mix[2][1], duration_s=dur[2][1])
    # the next message of the stream is number 2; a model without estimates leaves them out
    (second,) = enc.encode(**{k: v for k, v in a.items() if k not in ("mixing", "duration")})
    got2 = decode_message(RecognitionBatch, second)
    assert got2.counter == 2 and got2.mixing is None and got2.duration_s is None


def test_batch_encoder_splits_long_runs_and_stays_under_the_size_limit():
    enc = BatchEncoder("mocap", "m", "i", "tracking", [f"p{i}" for i in range(64)], adverbs=[3] * 64)
    a = _batch_arrays(600, 64)
    payloads = enc.encode(**a)
    assert len(payloads) > 2 and all(len(p) <= limits.MAX_JSON_BYTES for p in payloads)
    msgs = [decode_message(RecognitionBatch, p) for p in payloads]
    assert [m.counter for m in msgs] == list(range(1, len(msgs) + 1))
    assert sum((m.seq for m in msgs), []) == a["seq"].tolist()


def test_batch_encoder_refuses_non_finite_values():
    enc = BatchEncoder("robot", "ares", "i", "paper", ["jab"])
    a = _batch_arrays(3, 1)
    a["log_likelihood_ratio"][1, 0] = np.inf
    with pytest.raises(ValueError):
        enc.encode(**{k: v for k, v in a.items() if k not in ("mixing", "duration")})


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(stamp=d["stamp"][:-1]), "stamp has"),
    (lambda d: d["probability"][1].append(0.5), "probability must be"),
    (lambda d: d.update(primitives=["jab", "jab"]), "distinct"),
    (lambda d: d["probability"][0].__setitem__(0, 1.5), "less than or equal"),
    (lambda d: d.update(counter=0), "greater than or equal"),
])
def test_a_malformed_batch_is_rejected_with_the_reason(change, message):
    enc = BatchEncoder("robot", "ares", "i", "paper", ["jab", "hook"])
    a = _batch_arrays(3, 2)
    data = json.loads(enc.encode(**{k: v for k, v in a.items() if k not in ("mixing", "duration")})[0])
    change(data)
    with pytest.raises(CodecError, match=message):
        decode_message(RecognitionBatch, json.dumps(data))


def test_layout_mapper_is_bounded():
    reg = LayoutRegistry()
    mapper = LayoutMapper(["a"], registry=reg, max_layouts=3)
    for i in range(5):
        mapper.plan(reg.register(["a", f"b{i}"]))
    assert len(mapper) == 3


def test_stream_table_is_bounded_and_expires_idle_streams():
    table = StreamTable(max_streams=2, idle_timeout_s=10.0)
    assert table.add("a", StreamState("r", "a", last_seen=0.0)) and table.add("b", StreamState("r", "b", last_seen=5.0))
    assert not table.add("c", StreamState("r", "c"))  # full: the caller reports too_many_streams
    expired = table.expire(now=12.0)
    assert [k for k, _ in expired] == ["a"] and len(table) == 1 and table.get("b") is not None
    assert table.add("c", StreamState("r", "c", last_seen=12.0))


@pytest.mark.parametrize("value", [1e300, -1e300, limits.MAX_ABS_POSITION * 1.01])
def test_a_position_beyond_the_limit_is_rejected_by_both_paths_and_its_neighbours_kept(value):
    """A finite but absurd joint value (found by the fuzz: 1e300 rad poisoned the tracking model's
    stream state, NaN results ever after) is rejected as bad_value, in a block and alone."""
    mapper = LayoutMapper(DOFS)
    (good0, q0), (bad, _), (good2, q2) = frame(0), frame(1), frame(2)
    bad = bytearray(bad)
    bad[-8:] = np.float64(value).tobytes()  # the last joint
    block = decode_block([good0, bytes(bad), good2] * 2, mapper)
    assert [b.code for b in block.bad] == ["bad_value"] and block.bad[0].count == 2
    np.testing.assert_array_equal(block.positions, np.stack([cols(q0), cols(q2)] * 2))
    with pytest.raises(CodecError) as info:
        decode_single(bytes(bad), mapper)
    assert error_code(info.value) == "bad_value" and ares.DOF_NAMES[-1] in str(info.value)
    edge = bytearray(good0)
    edge[-8:] = np.float64(-limits.MAX_ABS_POSITION).tobytes()  # on the limit: accepted
    assert decode_single(bytes(edge), mapper)[0] == 0


# A block of one stream as the classifier drains it: many frames of one layout, a few unusual ones
# among them (velocities, names inline, another stream name, so another header length), values at
# the edges of the checks anywhere, now and then a frame cut short.
_EDGE_VALUES = st.sampled_from([0.0, -0.0, 1e-320, 2.5, -3.0, limits.MAX_ABS_POSITION, math.nan, math.inf,
                                -math.inf, 1e300, -1e300, np.frombuffer(b"\xff" * 8, "<f8")[0]])


@st.composite
def _stream_frames(draw):
    n = ares.DOF_COUNT
    count = draw(st.integers(1, 70))
    payloads = []
    for i in range(count):
        q = RNG.uniform(-2, 2, n)
        for _ in range(draw(st.integers(0, 2)) if draw(st.integers(0, 5)) == 0 else 0):
            q[draw(st.integers(0, n - 1))] = draw(_EDGE_VALUES)
        odd = draw(st.integers(0, 9)) == 0  # one frame in ten is unusual
        v = RNG.uniform(-1, 1, n) if odd and draw(st.booleans()) else None
        js = JointState(ares.DOF_NAMES, q, v, stamp=i * 0.0025, seq=i, stream="bench" if not odd or draw(st.booleans())
                        else "b" * draw(st.integers(0, 20)), source="" if not odd else draw(st.sampled_from(["", "f.bvh"])),
                        frame=-1)
        p = encode_joint_state(js, names_inline=odd and draw(st.booleans()))
        if odd and draw(st.integers(0, 4)) == 0:
            p = p[:draw(st.integers(0, len(p) - 1))]
        payloads.append(p)
    return payloads


def _codec_verdicts(payloads, dofs):
    """What the codec says of each frame alone: (seq, stamp, DOF columns) or None (rejected)."""
    registry = LayoutRegistry()
    registry.register(ares.DOF_NAMES, pin=True)
    out = []
    for p in payloads:
        try:
            js = decode_joint_state(p, registry)
        except CodecError:
            out.append(None)
            continue
        out.append((js.seq, js.stamp, js.positions[[ares.DOF_NAMES.index(d) for d in dofs]]))
    return out


@given(_stream_frames())
def test_block_and_single_decoders_return_the_codecs_values_for_every_block_composition(payloads):
    """Every frame the block decoder keeps has exactly the codec's seq, stamp and values (no offset
    slip at any run length, frame size or header length), the per-frame decoder with its header
    cache too, and both reject the same frames with the same codes."""
    dofs = ("r_shoulder_x", "spine_16_y", "spine_22_y", "l_wrist_z", ares.DOF_NAMES[-1])
    want = _codec_verdicts(payloads, dofs)
    kept = [w for w in want if w is not None]
    block = decode_block(payloads, LayoutMapper(dofs))
    assert block.seq.tolist() == [w[0] for w in kept] and block.stamp.tolist() == [w[1] for w in kept]
    np.testing.assert_array_equal(block.positions, np.array([w[2] for w in kept]).reshape(len(kept), len(dofs)))
    mapper, cache, codes = LayoutMapper(dofs), HeaderCache(), []
    for p, w in zip(payloads, want):
        try:
            seq, stamp, q = decode_single(p, mapper, cache)
        except CodecError as exc:
            assert w is None
            codes.append(error_code(exc))
            continue
        assert w is not None and (seq, stamp) == w[:2]
        np.testing.assert_array_equal(q, w[2])
    assert sorted(codes) == sorted(code for b in block.bad for code in [b.code] * b.count)


def test_a_non_finite_rejection_names_the_raw_bits_of_the_value():
    """The bits tell a sender's NaN (7ff8…) from a frame torn by the transport, where the NaN is
    another frame's ``frame`` field of -1 (ffff…, docs/classifier-service.md "Torn frames")."""
    mapper = LayoutMapper(DOFS)
    (good, _), (torn, _) = frame(0), frame(1)
    torn = bytearray(torn)
    i = frame_offsets(good)[3] + 8 * ares.DOF_NAMES.index("spine_16_y")
    torn[i:i + 8] = b"\xff" * 8
    block = decode_block([good, bytes(torn), good, good], mapper)
    assert [(b.code, b.count) for b in block.bad] == [("nan", 1)] and len(block) == 3
    assert "['spine_16_y'] (bits ffffffffffffffff)" in block.bad[0].detail
    with pytest.raises(CodecError) as info:
        decode_single(bytes(torn), mapper)
    assert error_code(info.value) == "nan" and "['spine_16_y'] (bits ffffffffffffffff)" in str(info.value)
    nan = bytearray(good)
    nan[-8:] = np.float64(np.nan).tobytes()
    assert "(bits 7ff8000000000000)" in decode_block([bytes(nan)] * 4, mapper).bad[0].detail
