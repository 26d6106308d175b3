"""``ares watch``: the live table of recognition results, fed over a real Zenoh router."""

from __future__ import annotations

import threading
import time

import pytest

from services.watch.main import key_expressions, main as watch_main
from shared import keys
from shared.codec import encode_message
from shared.messages import DecisionEvent, RecognitionResult


def result(stream: str, primitive: str, seq: int, p: float) -> RecognitionResult:
    return RecognitionResult(source="robot", stream=stream, primitive=primitive, seq=seq, stamp=seq * 0.01,
                             probability=p, log_likelihood_ratio=12.5 if p > 0.5 else -30.0, decision=p > 0.5,
                             phase=0.42, n=2, frames=seq + 1)


def test_key_expressions_follow_the_filters():
    assert key_expressions([], []) == ["recognition/*/*/*"]
    assert key_expressions(["robot/ares"], ["jab", "hook"]) == ["recognition/robot/ares/jab", "recognition/robot/ares/hook"]


def test_watch_shows_one_row_per_stream_and_primitive(router, bus, capsys):
    pubs = {(s, p): bus.declare_publisher(keys.recognition("robot", s, p)) for s in ("ares", "bob") for p in ("jab", "hook")}
    events = bus.declare_publisher(keys.recognition_events("robot", "ares", "jab"))
    garbage = bus.declare_publisher(keys.recognition("robot", "carl", "jab"))
    stop = threading.Event()

    def feed() -> None:
        seq = 0
        while not stop.is_set():
            for (s, p), pub in pubs.items():
                pub.put(encode_message(result(s, p, seq, 0.97 if p == "jab" and s == "ares" else 0.01)))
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
    assert int(ares_row.split()[-1]) >= 1  # decision changes counted from the events key
    bob_row = next(r for r in rows if r.strip().startswith("robot/bob"))
    assert "0.010" in bob_row and "no" in bob_row and "hook" not in out
    carl_row = next(r for r in rows if r.strip().startswith("robot/carl"))
    assert "bad payload" in carl_row  # shown, not fatal


@pytest.mark.parametrize("argv, message", [(["--stream", "robot"], "source/stream"),
                                           (["--primitive", "bad/name"], "primitive")])
def test_watch_rejects_bad_filters(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        watch_main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err
