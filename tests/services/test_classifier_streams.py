"""shared.streams: the classifier service's decoding and per-stream bookkeeping (no bus needed)."""

from __future__ import annotations

import numpy as np
import pytest

from shared import ares
from shared.codec import CodecError, JointState, LayoutRegistry, decode_message, encode_joint_state
from shared.messages import DecisionEvent, RecognitionResult
from shared.streams import (LayoutMapper, ResultEncoder, StreamState, StreamTable, advance, decode_block, decode_single,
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
