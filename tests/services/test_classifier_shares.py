"""Replicas of one classifier sharing the streams (``--group``): real classifier processes on a real
router; each frame of each stream gets exactly one result, both replicas do work, and when one
stops the other takes its streams over."""

from __future__ import annotations

import threading
import time
from collections import Counter

import numpy as np
import pytest
import zenoh

from shared import keys
from shared.codec import JOINT_FRAME_ENCODING, decode_message
from shared.messages import RecognitionResult, ServiceStats
from shared.shares import StreamShares, owner
from tests.conftest import wait_for
from tests.services.test_classifier_service import payload

STREAMS = [f"s{i}" for i in range(8)]


def test_every_stream_has_one_owner_and_only_a_leavers_streams_move(bus, router):
    from shared.bus import client_config, open_session

    sessions = [open_session(client_config(router)) for _ in range(3)]
    try:
        shares = [StreamShares(s, "g", name) for s, name in zip(sessions, "abc")]
        assert wait_for(lambda: all(len(s.members) == 3 for s in shares), 10)
        stream_keys = [keys.mocap_joint_states(f"x{i}") for i in range(300)]
        owners = [[s.owns(k) for s in shares] for k in stream_keys]
        assert all(sum(row) == 1 for row in owners)  # exactly one owner each
        per_member = np.sum(owners, axis=0)
        assert per_member.min() > 60, per_member  # ~100 each of 300
        before = {k: owner({"a", "b", "c"}, k) for k in stream_keys}
        shares[2].close()  # c leaves: its streams go to a or b, nobody else's move
        assert wait_for(lambda: len(shares[0].members) == 2 and len(shares[1].members) == 2, 10)
        for k in stream_keys:
            now = "a" if shares[0].owns(k) else "b"
            assert shares[0].owns(k) != shares[1].owns(k)
            assert before[k] == "c" or now == before[k]
    finally:
        for s in sessions:
            s.close()


class Results:
    """RecognitionResult seqs per stream and the classifiers' latest stats, by instance."""

    def __init__(self, session: zenoh.Session) -> None:
        self.seqs: dict[str, Counter] = {s: Counter() for s in STREAMS}
        self.stats: dict[str, ServiceStats] = {}
        self._lock = threading.Lock()
        session.declare_subscriber("recognition/mocap/*/jab", self._result)
        session.declare_subscriber("service/classifier/*/stats", self._stats)

    def _result(self, sample) -> None:
        r = decode_message(RecognitionResult, sample.payload.to_bytes())
        with self._lock:
            self.seqs[r.stream][r.seq] += 1

    def _stats(self, sample) -> None:
        st = decode_message(ServiceStats, sample.payload.to_bytes())
        with self._lock:
            self.stats[st.instance] = st

    def members(self, instance: str) -> float:
        with self._lock:
            st = self.stats.get(instance)
            return st.gauges.get("group_members", 0) if st else 0


@pytest.mark.slow
def test_replicas_split_the_streams_and_one_takes_over_when_the_other_stops(bus, router, spawn):
    results = Results(bus)
    replicas = {name: spawn("-m", "services.classifier", "jab", "--group", "jab", "--instance", name, "--connect",
                            router, "--stats-period-s", "0.2") for name in ("a", "b")}
    assert wait_for(lambda: results.members("a") == 2 and results.members("b") == 2, 60), \
        "".join(p.output() for p in replicas.values() if not p.alive())
    pubs = {s: bus.declare_publisher(keys.mocap_joint_states(s), encoding=JOINT_FRAME_ENCODING,
                                     congestion_control=zenoh.CongestionControl.BLOCK) for s in STREAMS}
    assert wait_for(lambda: all(p.matching_status.matching for p in pubs.values()), 20)
    q = np.zeros(132)

    def send(seqs: range) -> None:
        for seq in seqs:
            for s, pub in pubs.items():
                pub.put(payload(q, seq, inline=seq == 0))
            time.sleep(0.005)

    send(range(0, 40))
    assert wait_for(lambda: all(len(results.seqs[s]) == 40 for s in STREAMS), 20), \
        {s: len(c) for s, c in results.seqs.items()}
    time.sleep(0.3)
    assert all(set(c.values()) == {1} for c in results.seqs.values())  # one result per frame: no duplicates
    split = {owner({"a", "b"}, keys.mocap_joint_states(s)) for s in STREAMS}
    assert split == {"a", "b"}  # (these stream names hash to both replicas)
    by = {name: results.stats[name].counters for name in ("a", "b")}
    assert all(c["frames_classified"] > 0 and c["frames_not_ours"] > 0 for c in by.values()), by

    assert replicas["a"].terminate() == 0
    assert wait_for(lambda: results.members("b") == 1, 20)
    send(range(40, 80))
    assert wait_for(lambda: all(len(results.seqs[s]) == 80 for s in STREAMS), 20), \
        {s: len(c) for s, c in results.seqs.items()}  # b classifies every stream now, a's too
    assert replicas["b"].terminate() == 0
