"""BatchEncoder's compiled body (shared.batch_json) is byte for byte the JSON that json.dumps writes
of the same message, which the RecognitionBatch model reads back."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from shared import limits
from shared.messages import RecognitionBatch
from shared.streams import BatchEncoder

RNG = np.random.default_rng(44)
NAMES = ("jab", "hook", "elbow")


def reference(enc: BatchEncoder, counter: int, seq, stamp, frames, probability, llr, decision, phase,
              mixing=None, duration=None, adverbs=None) -> bytes:
    """The message by the rule the encoder documents, through json.dumps."""
    head = enc.head.decode()
    body = {"counter": counter, "seq": seq.tolist(), "stamp": stamp.tolist(), "frames": frames.tolist(),
            "probability": probability.tolist(), "log_likelihood_ratio": llr.tolist(), "decision": decision.tolist(),
            "phase": phase.tolist()}
    t, k = probability.shape
    if mixing is not None:
        sizes = adverbs or (mixing.shape[2],) * k

        def ok(i: int, j: int) -> bool:
            return all(map(math.isfinite, mixing[i, j, :sizes[j]].tolist())) and (
                duration is None or math.isfinite(duration[i, j]))

        body["mixing"] = [[mixing[i, j, :sizes[j]].tolist() if ok(i, j) else None for j in range(k)] for i in range(t)]
        if duration is not None:
            body["duration_s"] = [[float(duration[i, j]) if ok(i, j) else None for j in range(k)] for i in range(t)]
    elif duration is not None:
        body["duration_s"] = [[float(d) if math.isfinite(d) else None for d in row] for row in duration.tolist()]
    return (head + json.dumps(body, separators=(",", ":"), allow_nan=False)[1:]).encode()


def batch(t: int, k: int = 3, smax: int = 3, holes: float = 0.3):
    seq = RNG.integers(0, limits.MAX_SEQ, t)
    stamp = np.sort(RNG.uniform(0, 1e5, t))
    frames = np.arange(1, t + 1)
    probability = RNG.uniform(0, 1, (t, k))
    probability[RNG.uniform(0, 1, (t, k)) < 0.2] = 1.0  # the values a filter sits at
    probability[RNG.uniform(0, 1, (t, k)) < 0.2] = 0.0
    llr, phase = RNG.normal(0, 30, (t, k)), RNG.uniform(0, 1, (t, k))
    decision = RNG.uniform(0, 1, (t, k)) > 0.5
    mixing = RNG.normal(0, 1, (t, k, smax))
    mixing[RNG.uniform(0, 1, mixing.shape) < holes] = np.nan  # no estimate
    duration = RNG.uniform(0.2, 2, (t, k))
    duration[RNG.uniform(0, 1, duration.shape) < holes] = np.nan
    return seq, stamp, frames, probability, llr, decision, phase, mixing, duration


@pytest.mark.parametrize("adverbs", [None, (3, 3, 3), (2, 3, 1)])
@pytest.mark.parametrize("estimates", ["mixing", "mixing_only", "duration_only", "none"])
@pytest.mark.parametrize("frames", [1, 7])
def test_the_body_is_the_json_of_the_message(adverbs, estimates, frames):
    for trial in range(15):
        enc = BatchEncoder("mocap", "s/ü", "inst", "tracking", NAMES, adverbs)
        enc.counter = trial * 1000
        seq, stamp, fr, p, llr, d, ph, mixing, duration = batch(frames)
        mix = mixing if estimates in ("mixing", "mixing_only") else None
        dur = duration if estimates in ("mixing", "duration_only") else None
        (got,) = enc.encode(seq, stamp, fr, p, llr, d, ph, mix, dur)
        assert got == reference(enc, trial * 1000 + 1, seq, stamp, fr, p, llr, d, ph, mix, dur, adverbs)
        message = RecognitionBatch.model_validate_json(got)
        assert message.counter == enc.counter == trial * 1000 + 1 and message.seq == seq.tolist()


def test_views_and_other_dtypes_are_written_as_their_values():
    seq, stamp, fr, p, llr, d, ph, mixing, duration = batch(6)
    seq %= 2**31
    enc, ref = BatchEncoder("robot", "s", "i", "tracking", NAMES, (3, 3, 3)), BatchEncoder("robot", "s", "i", "tracking",
                                                                                          NAMES, (3, 3, 3))
    wide = np.concatenate([p, p], axis=1)[:, :3]  # a strided view
    (got,) = enc.encode(seq.astype(np.int32), stamp, fr.astype(np.uint16), wide, llr.T.copy().T, d, ph,
                        mixing, duration)
    (want,) = ref.encode(seq, stamp, fr, p, llr, d, ph, mixing, duration)
    assert got == want


def test_a_long_run_is_split_and_the_buffer_grows():
    enc = BatchEncoder("mocap", "s", "inst", "tracking", NAMES, (3, 3, 3))
    t = 3 * enc.rows_per_message + 5
    seq, stamp, fr, p, llr, d, ph, mixing, duration = batch(t, holes=0.0)
    messages = enc.encode(seq, stamp, fr, p, llr, d, ph, mixing, duration)
    assert len(messages) == 4 and enc.counter == 4
    assert all(len(m) <= limits.MAX_JSON_BYTES for m in messages)
    rows = [RecognitionBatch.model_validate_json(m) for m in messages]
    assert [r.counter for r in rows] == [1, 2, 3, 4]
    assert sum((r.seq for r in rows), []) == seq.tolist()
    assert sum((r.mixing for r in rows), []) == mixing.tolist()


def test_a_value_that_is_not_finite_is_refused_and_nothing_counted():
    enc = BatchEncoder("mocap", "s", "inst", "tracking", NAMES, None)
    seq, stamp, fr, p, llr, d, ph, _, _ = batch(4)
    for bad in ("stamp", "p", "llr", "ph"):
        args = {"stamp": stamp.copy(), "p": p.copy(), "llr": llr.copy(), "ph": ph.copy()}
        (args[bad].reshape(-1))[2] = np.nan if bad != "llr" else np.inf
        with pytest.raises(ValueError, match="not finite"):
            enc.encode(seq, args["stamp"], fr, args["p"], args["llr"], d, args["ph"])
    assert enc.counter == 0


def test_shapes_that_do_not_fit_are_refused():
    enc = BatchEncoder("mocap", "s", "inst", "tracking", NAMES, (3, 3, 3))
    seq, stamp, fr, p, llr, d, ph, mixing, duration = batch(4)
    with pytest.raises(ValueError, match="needs"):
        enc.encode(seq, stamp, fr, p[:, :2], llr, d, ph)
    with pytest.raises(ValueError, match="adverbs"):
        enc.encode(seq, stamp, fr, p, llr, d, ph, mixing[:, :, :2], duration)


@pytest.mark.parametrize("adverbs", [None, (2, 3, 1)])
def test_a_common_frame_is_encode_of_it_and_any_other_frame_is_left_to_the_caller(adverbs):
    for trial in range(30):
        common, general = (BatchEncoder("mocap", "s", "inst", "tracking", NAMES, adverbs) for _ in range(2))
        common.counter = general.counter = trial
        seq, stamp, fr, p, llr, d, ph, mixing, duration = batch(1)
        p[0, 0] = 1.0 + 1e-12 if trial % 3 == 0 else p[0, 0]  # rounding above 1: written as 1
        previous = d[0].copy()
        kind = trial % 5
        if kind == 1:
            previous[1] = not previous[1]  # a decision changed
        elif kind == 2:
            (p, llr, ph)[trial % 3][0, 2] = np.nan
        got = common.encode_common(int(seq[0]), float(stamp[0]), int(fr[0]), p, llr, d, ph, mixing, duration, previous)
        if kind in (1, 2):
            assert got is None and common.counter == trial
            continue
        (want,) = general.encode(seq, stamp, fr, np.minimum(p, 1.0), llr, d, ph, mixing, duration)
        assert got == want and common.counter == trial + 1
