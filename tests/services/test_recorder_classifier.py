"""The recorder with its default keys beside a classifier (issue 12): the classifier, whose
per-primitive results go out only while a subscriber matches them (``--per-primitive matched``),
publishes none for the recorder, and the recording still has every frame's results (the batches)
and the decision events, in MCAP and as the probability lanes in Rerun. Real Zenoh on loopback, the
real recognizer (``ares classify jab``, one primitive, the default model), a real recorder process,
the files read back with mcap's reader and the ``rerun`` CLI."""

from __future__ import annotations

import threading
from collections import Counter

import pytest

from services.classifier.main import ClassifierConfig, ClassifierService
from services.classifier.vocabulary import Vocabulary
from shared import ares, keys
from shared.codec import JointState, decode_message, encode_joint_state
from shared.messages import RecognitionBatch, RecognitionResult
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.recognition.synthetic import Step, body_stream
from tests.conftest import wait_for
from tests.services.test_classifier_service import Collector, publisher
from tests.services.test_recorder import read_mcap
from tests.shared.test_recording_rerun import scalar_row_counts

pytestmark = pytest.mark.slow


def test_default_keys_record_batches_and_events_without_making_the_classifier_publish_per_primitive(
        router, bus, spawn, tmp_path):
    jab = Primitive.load(PRIMITIVES_DIR / "jab.json")
    cfg = ClassifierConfig(primitive=["jab"], connect=[router], subscribe=["mocap/*/joint_states"], block_results=True,
                           stats_period_s=0.2)
    assert cfg.per_primitive == "matched"  # the default
    svc = ClassifierService(cfg, Vocabulary(cfg.model, [jab]))
    thread = threading.Thread(target=svc.run, name="classifier-under-test", daemon=True)
    thread.start()
    mcap, rrd = tmp_path / "r.mcap", tmp_path / "r.rrd"
    rec = spawn("-m", "services.recorder", "--connect", router, "--mcap", str(mcap), "--rrd", str(rrd),
                "--no-liveliness", "--instance", "rc")  # the default keys
    try:
        probe = bus.declare_publisher(keys.recognition_batch("mocap", "s"))  # is the recorder subscribed yet?
        assert wait_for(lambda: probe.matching_status.matching, timeout=30), rec.output()
        probe.undeclare()
        frames = publisher(bus, keys.mocap_joint_states("s"))  # the classifier is subscribed
        q, t, _ = body_stream([jab], [Step("hold", 0.3), Step("move", float(jab.durations.mean()), 0,
                                                               tuple(jab.exemplar_adverbs.mean(axis=0)))])

        def send(first: int, last: int) -> None:
            for i in range(first, last):
                frames.put(encode_joint_state(JointState(ares.DOF_NAMES, q[i], stamp=float(t[i]), seq=i, stream="s")))

        half = len(q) // 2
        send(0, half)
        assert wait_for(lambda: svc.counters["frames_classified"] == half, timeout=30), svc.counters
        out = svc.table.get("mocap/s/joint_states").extra["out"]
        assert out.wanted == [False] and svc.counters["results_published"] == 0, svc.counters
        assert svc.counters["batches_published"] >= 1
        # the counter is live: a subscriber on the per-primitive key makes the service publish them
        # (the recorder does not record them: not in its keys)
        results = Collector(bus, keys.recognition("mocap", "s", "jab"), RecognitionResult)
        assert wait_for(lambda: out.wanted == [True], timeout=10)
        send(half, len(q))
        assert wait_for(lambda: len(results.items) == len(q) - half, timeout=30), svc.counters
        assert results.items[-1][1].decision and svc.counters["events_published"] >= 1  # the jab was recognized
        counters = dict(svc.counters)
        assert counters["frames_classified"] == len(q) and counters["results_published"] == len(q) - half
        assert rec.terminate() == 0
    finally:
        svc.stop()
        thread.join(15)

    messages, _ = read_mcap(mcap)
    by_topic = Counter(ch.topic for _, ch, _ in messages)
    recognition = {k: n for k, n in by_topic.items() if k.startswith("recognition/")}
    assert recognition == {keys.recognition_batch("mocap", "s"): counters["batches_published"],
                           keys.recognition_events("mocap", "s", "jab"): counters["events_published"]}, recognition
    batches = [decode_message(RecognitionBatch, m.data) for _, ch, m in messages
               if ch.topic == keys.recognition_batch("mocap", "s")]
    assert [s for b in batches for s in b.seq] == list(range(len(q)))  # every frame's result, in order
    # Rerun: the lane of every frame, drawn from the batches, and the threshold beside it
    rows = scalar_row_counts(rrd)
    assert rows.get("/recognition/mocap/s/jab") == len(q), rows
    assert rows.get("/recognition/mocap/s/threshold", 0) >= 1, rows
