"""One classifier process hosting several primitives (issue 12), with the tracking model (issue 17):
real Zenoh on loopback, the real recognizers and primitive files."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import zenoh

from services.classifier.main import ClassifierConfig, ClassifierService
from services.classifier.vocabulary import JOINT_VOCABULARY, PEOPLE, ROBOT, Vocabulary, kind_of, recognizer_of
from shared import ares, keys, limits
from shared.codec import JointState, encode_joint_state
from shared.messages import DecisionEvent, ErrorReport, RecognitionBatch, RecognitionResult
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.recognition.recognizer import select_columns
from shared.recognition.synthetic import Step, body_stream
from tests.conftest import wait_for
from tests.services.test_classifier_service import Collector

FIVE = ("jab", "hook", "elbow", "shield", "uppercut")
HUMAN_PUNCH = PRIMITIVES_DIR / "segments" / "punch.primitive.json"


@pytest.fixture(scope="module")
def prims() -> list[Primitive]:
    return [Primitive.load(PRIMITIVES_DIR / f"{n}.json") for n in FIVE]


@pytest.fixture(scope="module")
def people() -> Primitive:
    return Primitive.load(HUMAN_PUNCH)


@pytest.fixture(scope="module")
def vocab(prims, people) -> Vocabulary:
    """The five robot primitives and the human punch: two recognizers (a kind each) in one process."""
    return Vocabulary("tracking", [*prims, people])


def centre(p: Primitive) -> tuple[float, ...]:
    pts = p.exemplar_adverbs
    return tuple(0.5 * (pts.min(axis=0) + pts.max(axis=0)))


def stream(prims: list[Primitive], order=(0, 4)) -> tuple[np.ndarray, np.ndarray]:
    """Whole-body frames (T, 132) and times of rests at the guard and the given primitives' movements."""
    steps = [Step("hold", 0.3)]
    for i in order:
        steps += [Step("move", float(prims[i].durations.mean()), i, centre(prims[i])), Step("goto", 0.4), Step("hold", 0.2)]
    q, t, _ = body_stream(prims, steps)
    return q, t


def payloads(q: np.ndarray, t: np.ndarray, first_seq: int = 0) -> list[bytes]:
    return [encode_joint_state(JointState(ares.DOF_NAMES, q[i], stamp=float(t[i]), seq=first_seq + i, stream="s"),
                               names_inline=False) for i in range(len(q))]


def start(router: str, vocab: Vocabulary, **kw) -> tuple[ClassifierService, threading.Thread]:
    cfg = ClassifierConfig(primitive=list(vocab.primitives), connect=[router], stats_period_s=0.2,
                           subscribe=["mocap/*/joint_states"], block_results=True, **kw)
    svc = ClassifierService(cfg, vocab)
    thread = threading.Thread(target=svc.run, name="classifier-under-test", daemon=True)
    thread.start()
    assert wait_for(lambda: bool(svc._workers), timeout=30)
    return svc, thread


@pytest.fixture
def service(router, vocab):
    svc, thread = start(router, vocab, instance="multi")
    yield svc
    svc.stop()
    thread.join(15)
    assert not thread.is_alive()


def wait_matched(session: zenoh.Session, key: str) -> None:
    """Frames fed straight into the service: wait until the subscription reached its session."""
    probe = session.declare_publisher(key)
    assert wait_for(lambda: probe.matching_status.matching, timeout=10)
    probe.undeclare()


def feed(service: ClassifierService, key: str, data: list[bytes], sizes) -> None:
    """Feed runs of these sizes (the frame path below 4, the block path from 4) straight into the service."""
    start = 0
    for size in sizes:
        with service._lock:
            service._process_stream(key, data[start:start + size])
        start += size
    assert start == len(data)


def test_primitives_are_grouped_by_kind(vocab, prims, people):
    from shared.evaluation.evaluate import ROBOT_PRIMITIVES

    assert JOINT_VOCABULARY == ROBOT_PRIMITIVES  # the filter the evaluation measures
    assert kind_of(prims[0]) == ROBOT and kind_of(people) == PEOPLE
    assert vocab.kinds == {ROBOT: FIVE, "people:punch": ("punch",)} and len(vocab.recognizers) == 2
    assert vocab.primitives == (*FIVE, "punch") and vocab.estimates
    robot_punch = Primitive.load(PRIMITIVES_DIR / "punch.json")  # the robot's, outside the evaluated vocabulary
    assert kind_of(robot_punch) == ROBOT and recognizer_of(robot_punch) == "robot:punch"


def test_one_process_equals_the_recognizers_batch_and_combined_equals_per_primitive(bus, service, vocab, prims):
    combined = Collector(bus, "recognition/mocap/*", RecognitionBatch)
    results = Collector(bus, "recognition/mocap/m/*", RecognitionResult)
    events = Collector(bus, "recognition/mocap/m/*/events", DecisionEvent)
    wait_matched(service.session, "recognition/mocap/m")
    wait_matched(service.session, "recognition/mocap/m/jab")
    q, t = stream(prims)
    data = payloads(q, t)
    sizes = [1, 5, 2, 30, 1, 3, 64, 7]
    sizes.append(len(data) - sum(sizes))
    feed(service, "mocap/m/joint_states", data, sizes)
    T, K = len(data), len(vocab.primitives)
    assert wait_for(lambda: sum(len(m.seq) for m in combined.where("recognition/mocap/m")) == T
                    and len(results.items) == T * K, timeout=30)
    msgs = combined.where("recognition/mocap/m")
    # one message per processed run (frames one at a time each get theirs), numbered without gaps
    assert [m.counter for m in msgs] == list(range(1, len(msgs) + 1))
    assert len(msgs) == sum(1 if s >= 4 else s for s in sizes)
    assert [s for m in msgs for s in m.seq] == list(range(T)) and msgs[0].instance == "multi"
    assert msgs[0].primitives == list(vocab.primitives) and msgs[0].model == "tracking"
    # equal to the recognizers' batch over the same stream, from a fresh state, bit for bit
    want = vocab.batch(np.ascontiguousarray(q[:, select_columns(vocab.dof_names, ares.DOF_NAMES)]), t, vocab.new_stream())
    got_p = np.array([r for m in msgs for r in m.probability])
    np.testing.assert_array_equal(got_p, np.clip(want.probability, 0, 1))
    np.testing.assert_array_equal(np.array([r for m in msgs for r in m.log_likelihood_ratio]), want.log_likelihood_ratio)
    np.testing.assert_array_equal(np.array([r for m in msgs for r in m.decision]), want.decision)
    np.testing.assert_array_equal(np.array([r for m in msgs for r in m.phase]), want.phase)
    mix = [row for m in msgs for row in m.mixing]
    for i in range(T):
        for j, name in enumerate(vocab.primitives):
            s = vocab.adverbs[j]
            if np.isfinite(want.mixing[i, j, :s]).all() and np.isfinite(want.duration[i, j]):
                assert mix[i][j] == want.mixing[i, j, :s].tolist()
            else:
                assert mix[i][j] is None
    # the tracking model recognizes both movements and says no at rest
    decided = np.array([r for m in msgs for r in m.decision])
    assert decided[:, 0].any() and decided[:, 4].any() and decided.sum(axis=1).max() <= 2
    assert not decided[:25].any()  # 0.3 s at the guard
    # every per-primitive result is the combined message's row for it
    flat = [(m, i) for m in msgs for i in range(len(m.seq))]
    for j, name in enumerate(vocab.primitives):
        per = results.where(keys.recognition("mocap", "m", name))
        assert [r.seq for r in per] == list(range(T))
        assert per == [m.result(i, name, n=1) for m, i in flat]
        ev = [e for k, e in events.items if k == keys.recognition_events("mocap", "m", name)]
        flips = np.flatnonzero(np.diff(np.r_[False, decided[:, j]]))
        assert [e.seq for e in ev] == flips.tolist()
    assert service.counters["results_published.jab"] == T and service.counters["batches_published"] == len(msgs)


def test_per_primitive_keys_are_published_only_while_subscribed(bus, router, vocab, prims):
    svc, thread = start(router, vocab, instance="matched")
    try:
        combined = Collector(bus, "recognition/mocap/u", RecognitionBatch)
        wait_matched(svc.session, "recognition/mocap/u")
        q, t = stream(prims, order=(0,))
        data = payloads(q, t)
        feed(svc, "mocap/u/joint_states", data[:40], [40])
        assert wait_for(lambda: sum(len(m.seq) for _, m in combined.items) == 40, timeout=20)
        assert svc.counters["results_published"] == 0 and svc.counters["batches_published"] == 1
        hook = Collector(bus, "recognition/mocap/u/hook", RecognitionResult)
        out = svc.table.get("mocap/u/joint_states").extra["out"]
        assert wait_for(lambda: out.wanted == [j == 1 for j in range(len(vocab.primitives))], timeout=10), out.wanted
        feed(svc, "mocap/u/joint_states", data[40:], [len(data) - 40])
        assert wait_for(lambda: len(hook.items) == len(data) - 40, timeout=20)
        assert svc.counters["results_published"] == svc.counters["results_published.hook"] == len(data) - 40
        assert [r.seq for _, r in hook.items] == list(range(40, len(data)))
    finally:
        svc.stop()
        thread.join(15)


def test_counter_is_contiguous_per_stream_and_losses_and_resets_are_counted(bus, service, prims):
    combined = Collector(bus, "recognition/mocap/*", RecognitionBatch)
    errors = Collector(bus, "service/classifier/multi/errors", ErrorReport)
    pa, pb = (bus.declare_publisher(keys.mocap_joint_states(s), congestion_control=zenoh.CongestionControl.BLOCK)
              for s in ("a", "b"))
    assert wait_for(lambda: pa.matching_status.matching and pb.matching_status.matching, timeout=20)
    q, t = stream(prims, order=(1,))
    da, db = payloads(q, t), payloads(q, t, first_seq=1000)
    for i in range(60):  # two streams interleaved, as a classifier hears them
        pa.put(da[i])
        pb.put(db[i])
    pa.put(da[65])  # five frames lost
    pa.put(payloads(q[:1], np.array([0.0]), first_seq=0)[0])  # time goes back: a replay restarting
    assert wait_for(lambda: sum(len(m.seq) for m in combined.where("recognition/mocap/a")) == 62
                    and sum(len(m.seq) for m in combined.where("recognition/mocap/b")) == 60, timeout=20)
    for s in ("a", "b"):
        msgs = combined.where(f"recognition/mocap/{s}")
        assert [m.counter for m in msgs] == list(range(1, len(msgs) + 1))  # per stream, no gap
    seqs = [x for m in combined.where("recognition/mocap/a") for x in m.seq]
    frames = [x for m in combined.where("recognition/mocap/a") for x in m.frames]
    assert seqs == [*range(60), 65, 0] and frames == [*range(1, 62), 1]  # reset: the stream starts again
    assert service.counters["dropped"] == 5
    assert wait_for(lambda: any(e.code == "time_backwards" for _, e in errors.items), timeout=10)


def test_bad_payloads_are_reported_and_the_stream_keeps_its_state(bus, service, prims):
    combined = Collector(bus, "recognition/mocap/g", RecognitionBatch)
    errors = Collector(bus, "service/classifier/multi/errors", ErrorReport)
    pub = bus.declare_publisher(keys.mocap_joint_states("g"), congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_for(lambda: pub.matching_status.matching, timeout=20)
    q, t = stream(prims, order=(0,))
    data = payloads(q, t)
    nan = q[10].copy()
    nan[ares.DOF_NAMES.index("l_elbow_y")] = np.nan
    bad = [b"garbage", data[10][:-8], encode_joint_state(JointState(ares.DOF_NAMES, nan, stamp=0.1, seq=10),
                                                          names_inline=False),
           encode_joint_state(JointState(("x_a", "x_b"), np.zeros(2), seq=10), names_inline=True)]
    for i in range(10):
        pub.put(data[i])
    for b in bad:
        pub.put(b)
    for i in range(10, 40):
        pub.put(data[i])
    assert wait_for(lambda: sum(len(m.seq) for _, m in combined.items) == 40, timeout=20)
    assert [s for _, m in combined.items for s in m.seq] == list(range(40))
    assert [f for _, m in combined.items for f in m.frames] == list(range(1, 41))  # state kept across the garbage
    assert wait_for(lambda: {e.code for _, e in errors.items} >= {"decode", "wrong_width", "nan", "missing_joints"},
                    timeout=10), [e.code for _, e in errors.items]
    assert service.counters["frames_rejected"] == 4


def test_paper_model_path_hosts_several_primitives(bus, router, prims):
    vocab = Vocabulary("paper", prims[:2], n=2)
    svc, thread = start(router, vocab, instance="paper2", model="paper")
    try:
        combined = Collector(bus, "recognition/mocap/p", RecognitionBatch)
        wait_matched(svc.session, "recognition/mocap/p")
        q, t = stream(prims, order=(0,))
        data = payloads(q, t)
        feed(svc, "mocap/p/joint_states", data, [2, 1, len(data) - 3])
        assert wait_for(lambda: sum(len(m.seq) for _, m in combined.items) == len(data), timeout=20)
        msgs = [m for _, m in combined.items]
        assert msgs[0].model == "paper" and msgs[0].mixing is None and msgs[0].duration_s is None
        from shared.recognition import Classifier

        for j, p in enumerate(prims[:2]):
            clf = Classifier(p, n=2)
            st = clf.new_stream()
            cols = [ares.DOF_NAMES.index(d) for d in p.dofs]
            want = [clf.push(st, np.ascontiguousarray(row[cols])).probability for row in q]
            assert [r[j] for m in msgs for r in m.probability] == want
    finally:
        svc.stop()
        thread.join(15)


def test_cli_takes_several_primitives_all_and_model_options(capsys):
    from services.classifier.main import main as classify_main
    from shared.config import load_config

    cfg = load_config(ClassifierConfig, ["jab", "hook", "--model", "paper", "--option", "noise_deg=0.5"])
    assert cfg.primitive_args == ["jab", "hook"] and cfg.model_options()["noise_deg"] == 0.5
    assert "jab" in load_config(ClassifierConfig, ["--all"]).primitive_args
    for argv, message in ((["jab", "--all"], "not both"), ([], "give the primitives"), (["jab", "jab"], "named twice"),
                          (["jab", "--option", "novalue"], "KEY=VALUE")):
        with pytest.raises(SystemExit) as exc:
            classify_main(argv)
        assert exc.value.code == 2 and message in capsys.readouterr().err, argv
    assert classify_main(["jab", "--option", "no_such_option=1", "--connect", "tcp/127.0.0.1:1"]) == 2
    assert "no_such_option" in capsys.readouterr().err



def test_a_state_that_gives_non_finite_results_is_reported_and_the_stream_starts_afresh(bus, service, prims,
                                                                                        monkeypatch):
    """Defence in depth behind the input limits: with the position limit lifted, a 1e300 rad frame (the
    fuzz's) turns a tracking stream's state NaN; its results are withheld, the error is reported and
    the stream starts again, rather than every later frame being lost."""
    monkeypatch.setattr(limits, "MAX_ABS_POSITION", float("inf"))
    combined = Collector(bus, "recognition/mocap/p", RecognitionBatch)
    errors = Collector(bus, "service/classifier/multi/errors", ErrorReport)
    wait_matched(service.session, "recognition/mocap/p")
    q, t = stream(prims, order=(0,))
    huge = q.copy()
    huge[10] = 1e300
    data = payloads(huge, t)
    feed(service, "mocap/p/joint_states", data[:40], [10, 1, 29])
    assert wait_for(lambda: sum(len(m.seq) for m in combined.where("recognition/mocap/p")) == 39, timeout=20)
    seqs = [x for m in combined.where("recognition/mocap/p") for x in m.seq]
    assert seqs == [*range(10), *range(11, 40)]  # frame 10's results withheld, the rest published
    state = service.table.get("mocap/p/joint_states")
    assert state.resets == 1
    assert wait_for(lambda: any(e.code == "internal" and "reset" in e.detail for _, e in errors.items), timeout=10)
