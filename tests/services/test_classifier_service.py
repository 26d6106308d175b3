"""The classifier service over a real Zenoh router with the real recognition core and primitive files."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from services.classifier.main import ClassifierConfig, ClassifierService, main as classify_main
from services.classifier.vocabulary import Vocabulary
from shared import ares, keys
from shared.codec import JointState, decode_message, encode_joint_state
from shared.messages import DecisionEvent, ErrorReport, RecognitionResult, ServiceStats
from shared.primitive import Primitive
from shared.recognition import Classifier
from tests.conftest import wait_for

REPO = Path(__file__).resolve().parents[2]
PRIMS = REPO / "models" / "primitives"


@pytest.fixture(scope="module")
def jab() -> Primitive:
    return Primitive.load(PRIMS / "jab.json")


@pytest.fixture(scope="module")
def hook() -> Primitive:
    return Primitive.load(PRIMS / "hook.json")


@pytest.fixture(scope="module")
def jab_classifier(jab) -> Classifier:
    return Classifier(jab, n=2)


@pytest.fixture(scope="module")
def jab_paper(jab) -> Vocabulary:
    """The service's paper-model path (§V): its results must equal the Classifier's, exactly."""
    return Vocabulary("paper", [jab], n=2)


def performance(primitive: Primitive, frames: int = 60, exemplar: int = 0) -> np.ndarray:
    """(frames, 132) Ares frames of a primitive's exemplar (other DOFs at zero)."""
    index = [ares.DOF_NAMES.index(d) for d in primitive.dofs]
    full = np.zeros((frames, ares.DOF_COUNT))
    full[:, index] = primitive.exemplar_trajectory(exemplar, np.linspace(0.0, 1.0, frames))
    return full


def payload(q: np.ndarray, seq: int, stamp: float | None = None, inline: bool = False) -> bytes:
    return encode_joint_state(JointState(ares.DOF_NAMES, q, stamp=seq * 0.01 if stamp is None else stamp, seq=seq,
                                         stream="t"), names_inline=inline)


class Collector:
    """Decoded messages of one type from a key expression, in arrival order."""

    def __init__(self, bus: zenoh.Session, key: str, cls) -> None:
        self.items: list = []
        self._lock = threading.Lock()
        self._cls = cls  # before subscribing: a sample may arrive at once
        self._sub = bus.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        item = decode_message(self._cls, sample.payload.to_bytes())
        with self._lock:
            self.items.append((str(sample.key_expr), item))

    def where(self, key: str) -> list:
        with self._lock:
            return [m for k, m in self.items if k == key]


@pytest.fixture
def service(router, jab_paper):
    # block_results: these tests count every result; with the default DROP a loaded machine may drop some
    cfg = ClassifierConfig(primitive="jab", model="paper", connect=[router], stats_period_s=0.2,
                           subscribe=["mocap/*/joint_states"], block_results=True)
    svc = ClassifierService(cfg, jab_paper)
    thread = threading.Thread(target=svc.run, name="classifier-under-test", daemon=True)
    thread.start()
    assert wait_for(lambda: bool(svc._workers), timeout=30)
    yield svc
    svc.stop()
    thread.join(15)
    assert not thread.is_alive()


def publisher(bus: zenoh.Session, key: str) -> zenoh.Publisher:
    """A lossless publisher (BLOCK): the tests count frames, and DROP may lose some on a loaded machine."""
    pub = bus.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_for(lambda: pub.matching_status.matching, timeout=20)
    return pub


def expected(clf: Classifier, primitive_frames: np.ndarray) -> list:
    state = clf.new_stream()
    return [clf.push(state, np.ascontiguousarray(q)) for q in primitive_frames]


def test_exemplar_is_recognized_other_primitive_is_not_and_streams_are_independent(bus, service, jab, hook,
                                                                                   jab_classifier):
    results = Collector(bus, "recognition/mocap/*/jab", RecognitionResult)
    events = Collector(bus, "recognition/mocap/*/jab/events", DecisionEvent)
    ka, kb = keys.mocap_joint_states("a"), keys.mocap_joint_states("b")
    pa, pb = publisher(bus, ka), publisher(bus, kb)
    fa, fb = performance(jab), performance(hook)
    for i in range(len(fa)):  # interleaved, as many streams arrive at a classifier
        pa.put(payload(fa[i], i))
        pb.put(payload(fb[i], i))
    ra, rb = keys.recognition("mocap", "a", "jab"), keys.recognition("mocap", "b", "jab")
    assert wait_for(lambda: len(results.where(ra)) == 60 and len(results.where(rb)) == 60, timeout=20)
    got_a, got_b = results.where(ra), results.where(rb)
    assert [r.seq for r in got_a] == list(range(60)) and [r.frames for r in got_a] == list(range(1, 61))
    assert np.mean([r.decision for r in got_a]) == 1.0  # the jab is a jab, every frame (measured)
    assert np.mean([r.decision for r in got_b]) < 0.15  # the hook is not but near the shared guard: measured 7/60
    # independent streams: each equals the classifier pushed with that stream alone, exactly
    for got, frames in ((got_a, fa), (got_b, fb)):
        want = expected(jab_classifier, frames[:, [ares.DOF_NAMES.index(d) for d in jab.dofs]])
        assert [r.probability for r in got] == [w.probability for w in want]
        assert [r.log_likelihood_ratio for r in got] == [w.log_likelihood_ratio for w in want]
        assert [r.phase for r in got] == [w.phase for w in want]
    assert got_a[10].stamp == pytest.approx(0.10) and got_a[0].n == 2 and got_a[0].source == "mocap"
    # decision events: one per change, matching the per-frame decisions
    ev_b = events.where(keys.recognition_events("mocap", "b", "jab"))
    decisions_b = [False] + [r.decision for r in got_b]
    assert len(ev_b) == sum(x != y for x, y in zip(decisions_b, decisions_b[1:])) > 0


def test_block_and_frame_paths_agree_with_push(bus, service, jab, jab_classifier):
    """Batches of 1..30 frames of one stream (frame path below 4, block path above) give push's results."""
    results = Collector(bus, "recognition/mocap/c/jab", RecognitionResult)
    # Frames go straight into the service here, not over the bus, so nothing orders them after
    # the subscription's arrival at the service's session: wait until it has arrived.
    probe = service.session.declare_publisher("recognition/mocap/c/jab")
    assert wait_for(lambda: probe.matching_status.matching, timeout=10)
    probe.undeclare()
    frames = performance(jab, frames=59)
    payloads = [payload(q, i, inline=(i == 20)) for i, q in enumerate(frames)]
    start = 0
    for size in (1, 5, 2, 10, 1, 3, 30, 7):
        with service._lock:
            service._process_stream("mocap/c/joint_states", payloads[start:start + size])
        start += size
    assert wait_for(lambda: len(results.items) == 59, timeout=20)
    want = expected(jab_classifier, frames[:, [ares.DOF_NAMES.index(d) for d in jab.dofs]])
    got = [r for _, r in results.items]
    assert [r.seq for r in got] == list(range(59))
    assert [(r.probability, r.log_likelihood_ratio, r.decision, r.phase, r.frames) for r in got] == \
           [(w.probability, w.log_likelihood_ratio, w.decision, w.phase, w.frames) for w in want]


def test_bad_frames_are_reported_and_the_good_stream_keeps_being_classified(bus, service, jab):
    errors = Collector(bus, "service/classifier/jab/errors", ErrorReport)
    results = Collector(bus, "recognition/mocap/*/jab", RecognitionResult)
    stats = Collector(bus, keys.service_stats("classifier", "jab"), ServiceStats)
    good, bad = publisher(bus, keys.mocap_joint_states("good")), publisher(bus, keys.mocap_joint_states("bad"))
    frames = performance(jab, frames=40)
    for i in range(10):
        good.put(payload(frames[i], i))
    nan = frames[10].copy()
    nan[ares.DOF_NAMES.index(jab.dofs[0])] = np.nan
    short = payload(frames[10], 10)[:-16]
    unknown = encode_joint_state(JointState(("never_announced_a", "never_announced_b"), np.zeros(2), seq=1),
                                 names_inline=False)
    other_robot = encode_joint_state(JointState(("other_robot_a", "other_robot_b"), np.zeros(2), seq=1),
                                     names_inline=True)
    for p in (b"not a frame at all", encode_joint_state(JointState(ares.DOF_NAMES, nan, seq=10), names_inline=False),
              short, unknown, other_robot):
        bad.put(p)
        good.put(p)  # the good stream's own garbage must not cost it its state
    for i in range(10, 20):
        good.put(payload(frames[i], i))
    good.put(payload(frames[20], 25))  # five frames lost: counted as dropped
    good.put(payload(frames[21], 0, stamp=0.0))  # time goes back (a replay restarting): state reset
    good.put(payload(frames[22], 1, stamp=0.01))
    rk = keys.recognition("mocap", "good", "jab")
    assert wait_for(lambda: len(results.where(rk)) == 23, timeout=20)
    got = results.where(rk)
    assert [r.seq for r in got] == [*range(20), 25, 0, 1]
    assert [r.frames for r in got] == [*range(1, 22), 1, 2]  # reset: the window starts again
    assert got[19].frames == 20  # the garbage between seq 9 and 10 did not reset the good stream
    def codes_by_key() -> dict[str, set[str]]:
        by: dict[str, set[str]] = {}
        for _, e in list(errors.items):
            by.setdefault(e.key, set()).add(e.code)
        return by

    bad_codes = {"decode", "nan", "wrong_width", "unknown_layout", "missing_joints"}
    # each stream's reports arrive in their own time: wait for both keys'
    assert wait_for(lambda: codes_by_key().get("mocap/bad/joint_states", set()) >= bad_codes
                    and "time_backwards" in codes_by_key().get("mocap/good/joint_states", set()), timeout=20), codes_by_key()
    nan_report = next(e for _, e in errors.items if e.code == "nan")
    assert jab.dofs[0] in nan_report.detail and nan_report.service == "classifier"
    assert wait_for(lambda: any(s.counters.get("dropped") == 5 and s.counters.get("frames_rejected") == 10
                                for _, s in stats.items), timeout=5)
    assert service.table.get("mocap/bad/joint_states") is not None  # the bad stream is tracked, classifies nothing
    assert not results.where(keys.recognition("mocap", "bad", "jab"))


def test_hostile_seqs_stamps_and_layouts_never_reach_a_result_or_a_counter(bus, service, jab):
    """Finding 6: one frame with seq 2^62 set `dropped` to 4.6e18; finding 2: a frame stamped 1e300
    was copied into the result (and killed the recorder downstream); finding 5: 20,000 frames each
    announcing a new layout took a classifier from 204 to 453 MB."""
    errors = Collector(bus, "service/classifier/jab/errors", ErrorReport)
    results = Collector(bus, "recognition/mocap/*/jab", RecognitionResult)
    stats = Collector(bus, keys.service_stats("classifier", "jab"), ServiceStats)
    pub = publisher(bus, keys.mocap_joint_states("h"))
    frames = performance(jab, frames=30)
    for i in range(10):
        pub.put(payload(frames[i], i))
    for seq, stamp in ((2**62, 0.1), (11, 1e300), (12, float("inf")), (13, -1.0)):
        bad = bytearray(payload(frames[10], 10))
        bad[8:16] = int(seq).to_bytes(8, "little")
        bad[16:24] = np.float64(stamp).tobytes()
        pub.put(bytes(bad))
    for i in range(10, 20):  # from seq 2^40 + 10 on: a jump, a discontinuity, not 2^40 lost frames
        pub.put(payload(frames[i], i + 2**40, stamp=0.01 * i))
    rk = keys.recognition("mocap", "h", "jab")
    assert wait_for(lambda: len(results.where(rk)) == 20, timeout=20)
    got = results.where(rk)
    assert all(r.stamp < 1.0 for r in got)  # no rejected stamp ever republished
    assert [r.seq for r in got] == [*range(10), *(i + 2**40 for i in range(10, 20))]

    def counted(s: ServiceStats) -> bool:
        c = s.counters
        return (c.get("frames_rejected") == 4 and c.get("seq_jumps") == 1 and c.get("error.bad_seq") == 1
                and c.get("error.bad_time") == 2 and c.get("error.nan") == 1)
    assert wait_for(lambda: any(counted(s) for _, s in stats.items), timeout=10), stats.items[-1][1].counters
    assert all(s.counters.get("dropped", 0) == 0 for _, s in stats.items)
    assert {"bad_seq", "bad_time", "nan", "seq_jump"} <= {e.code for _, e in errors.items}

    # a flood of never-seen layouts (paced, so what grows is what is kept): the registry stays bounded
    flood = publisher(bus, keys.mocap_joint_states("flood"))
    rss0 = service._process.memory_info().rss
    for i in range(20_000):
        names = tuple(f"flood{i}_{k}" for k in range(4))
        flood.put(encode_joint_state(JointState(names, np.zeros(4), stamp=0.01 * i, seq=i, stream="flood")))
        if i % 500 == 499:
            time.sleep(0.1)
    assert wait_for(lambda: service.counters["frames_in"] >= 20_000 + 24, timeout=60)
    from shared.codec import LAYOUTS

    assert len(LAYOUTS) <= 1 + 64 and len(service.mapper) <= 64
    growth = (service._process.memory_info().rss - rss0) / 2**20
    print(f"classifier RSS +{growth:.0f} MB over 20,000 new layouts")
    assert growth < 40, growth


def test_folded_error_reports_add_up_to_what_was_rejected(bus, service):
    """Finding 6: folding errors into one report a second lost the rest of a burst (230 rejected,
    the reports carried 124). Every report's count now adds up to the counter."""
    errors = Collector(bus, "service/classifier/jab/errors", ErrorReport)
    pub = publisher(bus, keys.mocap_joint_states("burst"))
    for _ in range(230):
        pub.put(b"not a frame at all")
    assert wait_for(lambda: service.counters["error.decode"] >= 230, timeout=20)
    total = lambda: sum(e.count for k, e in errors.items if e.code == "decode" and e.key == "mocap/burst/joint_states")
    assert wait_for(lambda: total() == 230, timeout=5), total()
    time.sleep(1.5)
    assert total() == 230 and service.counters["error.decode"] == 230


def test_publish_every_decimates_but_never_hides_a_decision_change(router, bus, jab, hook, jab_classifier, jab_paper):
    cfg = ClassifierConfig(primitive="jab", model="paper", connect=[router], stats_period_s=0.5,
                           subscribe=["mocap/*/joint_states"], publish_every=10, instance="decimated", block_results=True)
    svc = ClassifierService(cfg, jab_paper)
    thread = threading.Thread(target=svc.run, daemon=True)
    thread.start()
    try:
        results = Collector(bus, "recognition/mocap/d/jab", RecognitionResult)
        events = Collector(bus, "recognition/mocap/d/jab/events", DecisionEvent)
        pub = publisher(bus, keys.mocap_joint_states("d"))
        frames = np.vstack([performance(hook, 30), performance(jab, 30)])
        for i, q in enumerate(frames):
            pub.put(payload(q, i))
        want = expected(jab_classifier, frames[:, [ares.DOF_NAMES.index(d) for d in jab.dofs]])
        decisions = [False] + [w.decision for w in want]
        change_frames = {i + 1 for i in range(60) if decisions[i] != decisions[i + 1]}
        expect_frames = sorted({f for f in range(1, 61) if f % 10 == 0} | change_frames)
        assert wait_for(lambda: len(results.items) == len(expect_frames), timeout=20)
        assert [r.frames for _, r in results.items] == expect_frames
        assert len(events.items) == len(change_frames) > 0
    finally:
        svc.stop()
        thread.join(15)


def test_bad_primitive_and_config_are_clear_errors(capsys):
    assert classify_main(["no_such_primitive", "--connect", "tcp/127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "no primitive 'no_such_primitive'" in err and "jab" in err  # lists the known ones
    with pytest.raises(SystemExit) as exc:
        classify_main(["jab", "--n", "0"])
    assert exc.value.code == 2 and "n must be" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        classify_main(["jab", "--threshold", "1.0"])
    assert exc.value.code == 2 and "threshold must be in [0, 1)" in capsys.readouterr().err


@pytest.mark.slow
def test_classifier_process_classifies_and_exits_0_on_sigterm(bus, router, spawn, jab):
    """Multi-process: `python -m services.classifier jab` as users run it (the default, tracking model)."""
    from shared.recognition.synthetic import Step, body_stream
    from shared.messages import RecognitionBatch

    alive: set[str] = set()
    bus.liveliness().declare_subscriber("service/classifier/**", lambda s: (
        alive.add if s.kind == zenoh.SampleKind.PUT else alive.discard)(str(s.key_expr)), history=True)
    results = Collector(bus, "recognition/robot/*/jab", RecognitionResult)
    combined = Collector(bus, "recognition/robot/*", RecognitionBatch)
    proc = spawn("-m", "services.classifier", "jab", "--connect", router, "--stats-period-s", "0.2", "--block-results")
    assert wait_for(lambda: "service/classifier/jab" in alive, timeout=60), proc.output()
    pub = publisher(bus, keys.joint_states("ares"))
    q, t, labels = body_stream([jab], [Step("hold", 0.2), Step("move", float(jab.durations.mean()), 0,
                                                                 tuple(jab.exemplar_adverbs.mean(axis=0)))])
    for i in range(len(q)):
        pub.put(payload(q[i], i, stamp=float(t[i])))
    assert wait_for(lambda: len(results.items) == len(q) and sum(len(m.seq) for _, m in combined.items) == len(q),
                    timeout=20)
    assert results.items[-1][0] == "recognition/robot/ares/jab" and results.items[-1][1].decision
    assert not any(r.decision for _, r in results.items[:15])  # at the guard
    assert combined.items[-1][0] == "recognition/robot/ares" and combined.items[-1][1].primitives == ["jab"]
    assert proc.terminate() == 0
    assert wait_for(lambda: "service/classifier/jab" not in alive, timeout=20)
