"""``ares watch``: the live table of recognition results, fed over a real Zenoh router."""

from __future__ import annotations

import threading
import time

import pytest

from services.watch.main import counter_of, key_expressions, main as watch_main
from shared import keys
from shared.codec import encode_message
from shared.messages import DecisionEvent, RecognitionBatch


def batch(stream: str, counter: int, seq: int, p_jab: float, p_hook: float) -> RecognitionBatch:
    return RecognitionBatch(source="robot", stream=stream, instance="c", model="tracking", primitives=["jab", "hook"],
                            counter=counter, seq=[seq], stamp=[seq * 0.01], frames=[seq + 1],
                            probability=[[p_jab, p_hook]], log_likelihood_ratio=[[12.5 if p_jab > 0.5 else -30.0, -30.0]],
                            decision=[[p_jab > 0.5, p_hook > 0.5]], phase=[[0.42, 0.0]])


def cells(row: str) -> list[str]:
    return [c.strip() for c in row.split("│")]


def test_key_expressions_follow_the_filters():
    assert key_expressions([]) == ["recognition/*/*"]
    assert key_expressions(["robot/ares", "mocap/*"]) == ["recognition/robot/ares", "recognition/mocap/*"]


def test_counter_is_read_from_the_bytes():
    assert counter_of(encode_message(batch("ares", 123, 5, 0.9, 0.1))) == 123 and counter_of(b"{}") is None


def test_watch_shows_one_row_per_stream_and_primitive_from_the_combined_results(router, bus, capsys):
    pubs = {s: bus.declare_publisher(keys.recognition_batch("robot", s)) for s in ("ares", "bob")}
    events = bus.declare_publisher(keys.recognition_events("robot", "ares", "jab"))
    garbage = bus.declare_publisher(keys.recognition_batch("robot", "carl"))
    stop = threading.Event()

    def feed() -> None:
        seq = counter = 0
        while not stop.is_set():
            counter += 1
            for s, pub in pubs.items():
                if s == "bob" and counter % 10 == 5:
                    continue  # one message in ten lost on bob's stream
                pub.put(encode_message(batch(s, counter, seq, 0.97 if s == "ares" else 0.01, 0.01)))
            if seq and seq % 25 == 0:  # the watch subscribes while this runs: repeat
                events.put(encode_message(DecisionEvent(source="robot", stream="ares", primitive="jab", seq=5,
                                                        stamp=0.05, decision=True, probability=0.97)))
            garbage.put(b"{not json")
            seq += 1
            time.sleep(0.02)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        code = watch_main(["--connect", router, "--primitive", "jab", "--duration-s", "2", "--plain"])
    finally:
        stop.set()
        feeder.join(5)
    out = capsys.readouterr().out
    assert code == 0
    rows = [line for line in out.splitlines() if line.strip().startswith("robot/")]
    assert len(rows) == 3, out  # hook filtered out; ares, bob and carl
    ares_row = next(r for r in rows if r.strip().startswith("robot/ares"))
    assert "jab" in ares_row and "0.970" in ares_row and "YES" in ares_row
    assert int(cells(ares_row)[-1]) >= 1 and int(cells(ares_row)[-2]) == 0  # changes from the events key; none lost
    bob_row = next(r for r in rows if r.strip().startswith("robot/bob"))
    assert "0.010" in bob_row and "no" in bob_row and "hook" not in out
    assert int(cells(bob_row)[-2]) >= 5  # the lost messages, by their counter (~2 s at 50 Hz, 1 in 10)
    carl_row = next(r for r in rows if r.strip().startswith("robot/carl"))
    assert "bad payload" in carl_row  # shown, not fatal


@pytest.mark.parametrize("argv, message", [(["--stream", "robot"], "source/stream"),
                                           (["--primitive", "bad/name"], "primitive")])
def test_watch_rejects_bad_filters(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        watch_main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err
