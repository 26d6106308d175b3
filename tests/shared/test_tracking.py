"""The tracking recognizer: equal to its plain-Python reference, and each behaviour of issue 17 on
the real primitives (held postures, the other arm, reversed movements, noise, mixing estimates)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from shared import ares
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.recognition import RecognitionInputError
from shared.recognition.recognizer import DEFAULT_MODEL, MODELS, make_recognizer, select_columns
from shared.recognition.synthetic import Step, body_stream, random_adverbs
from shared.recognition.templates import TemplateSettings, build_templates, load_or_build
from shared.recognition.tracking import TrackingRecognizer
from shared.recognition.tracking_model import IMPROVEMENTS, TrackingOptions

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from reference_tracking import ReferenceTracker  # noqa: E402

NAMES = ("jab", "hook", "elbow", "shield", "uppercut")
RATE = 100.0


@pytest.fixture(scope="module")
def prims() -> list[Primitive]:
    return [Primitive.load(PRIMITIVES_DIR / f"{n}.json") for n in NAMES]


@pytest.fixture(scope="module")
def rec(prims) -> TrackingRecognizer:
    return TrackingRecognizer(prims)


def columns(rec, q: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(q[:, select_columns(rec.dof_names, ares.DOF_NAMES)])


def centre(p: Primitive) -> tuple[float, ...]:
    pts = p.exemplar_adverbs
    return tuple(0.5 * (pts.min(axis=0) + pts.max(axis=0)))


def mid_duration(p: Primitive) -> float:
    return float(p.durations.mean())


def onset_mask(labels: np.ndarray, frames: int = 10) -> np.ndarray:
    """True on the first ``frames`` frames (100 ms at 100 Hz) of every labelled movement."""
    out = np.zeros(labels.shape, dtype=bool)
    starts = np.flatnonzero((labels >= 0) & np.r_[True, labels[1:] != labels[:-1]])
    for s in starts:
        out[s: s + frames] = True
    return out


# ---------------------------------------------------------------------------------- reference
def _reference_case(prims, options: dict, noise_deg: float, seed: int):
    two = [prims[0], prims[4]]  # a left-arm and a right-arm primitive
    steps = [Step("hold", 0.2), Step("move", 0.4, 0, centre(two[0])), Step("goto", 0.5), Step("hold", 0.2),
             Step("move", 0.62, 1, tuple(random_adverbs(two[1], np.random.default_rng(seed)))),
             Step("goto", 0.4)]
    q, t, _ = body_stream(two, steps)
    if noise_deg:
        q = q + math.radians(noise_deg) * np.random.default_rng(seed).standard_normal(q.shape)
    return two, q, t


@pytest.mark.parametrize("options,noise,prune", [
    ({}, 0.0, True),
    ({}, 0.5, True),
    ({"beam": 1e300, "max_tracks": 4096}, 0.0, False),  # nothing pruned on either side
    ({"joint": False}, 0.3, True),
    ({"tolerance": False}, 0.0, True),
    ({"rest": False, "timing": False}, 0.0, True),
    ({"whole_body": False, "noise_deg": 0.4}, 0.4, True),
])
def test_kernel_equals_the_reference(prims, options, noise, prune):
    two, q, t = _reference_case(prims, options, noise, seed=3)
    fast = TrackingRecognizer(two, **options)
    cols = columns(fast, q)
    got = fast.batch(cols, t)
    runs = [(f.primitives, ReferenceTracker(f.model, prune=prune).run(f.model.body.frame_columns(cols[:, f.columns]), t))
            for f in fast.filters]  # one filter, or one per primitive (whole_body off)
    want = {key: np.concatenate([r[key] for _, r in runs], axis=1) for key in
            ("probability", "log_likelihood_ratio", "decision", "phase", "mixing", "duration")}
    want["tracks"] = np.sum([r["tracks"] for _, r in runs], axis=0)
    assert [i for p, _ in runs for i in p] == list(range(len(two)))
    np.testing.assert_allclose(got.probability, want["probability"], rtol=0, atol=1e-8)
    if len(runs) == 1:
        np.testing.assert_array_equal(got.decision, want["decision"])
    np.testing.assert_allclose(np.clip(got.log_likelihood_ratio, -700, 700),
                               np.clip(want["log_likelihood_ratio"], -700, 700), rtol=1e-7, atol=1e-5)
    # a track ends at the first frame at or past its estimated end: unpruned, one of the hundreds of
    # hopeless tracks may end a frame apart
    assert np.abs(got.hypotheses - want["tracks"]).max() <= (0 if prune else 1)
    # The best track's estimates, where they matter (the primitive not negligible): the same up to
    # summation order (A is ill-conditioned along the small components), except where two tracks
    # tie for best (unpruned: many near-equal ones).
    live = want["probability"] >= 1e-3
    same = np.isclose(got.phase, want["phase"], rtol=0, atol=1e-4) | ~live
    same &= (np.isnan(got.duration) == np.isnan(want["duration"])) | ~live
    same &= np.isclose(np.nan_to_num(got.duration), np.nan_to_num(want["duration"]), rtol=1e-4) | ~live
    same &= (np.isnan(got.mixing) == np.isnan(want["mixing"])).all(axis=2) | ~live
    assert same.all(axis=1).mean() >= (1.0 if prune else 0.97), f"estimates differ on {np.argwhere(~same)[:5]}"
    # both outcomes occur, so the comparison covered recognitions and rejections
    assert got.decision.any() and not got.decision.all()


def test_kernel_equals_the_reference_for_a_primitive_performed_by_people(prims):
    """The committed human punch (arm features, the data's tolerance, no still hold) beside the jab."""
    punch = Primitive.load(PRIMITIVES_DIR / "segments" / "punch.primitive.json")
    two = [prims[0], punch]
    from shared.control.posture import Posture

    start = Posture.load().vector(ares.DOF_NAMES)
    for d, v in punch.precondition.joints.items():  # the punch's own start posture (a boxer's guard)
        start[ares.DOF_NAMES.index(d)] = v
    q, t, _ = body_stream(two, [Step("hold", 0.3), Step("move", 0.4, 0, centre(prims[0])), Step("goto", 0.5),
                                Step("goto", 0.5, target=tuple(start)), Step("hold", 0.2),
                                Step("move", 0.3, 1, centre(punch)), Step("hold", 0.3), Step("goto", 0.5)])
    q = q + math.radians(0.3) * np.random.default_rng(4).standard_normal(q.shape)
    fast = TrackingRecognizer(two)
    assert fast.filters[0].model.prims[1].people and not fast.filters[0].model.prims[0].people
    body = fast.filters[0].model.body
    cols = columns(fast, q)
    got = fast.batch(cols, t)
    want = ReferenceTracker(fast.filters[0].model, prune=True).run(body.frame_columns(cols), t)
    np.testing.assert_allclose(got.probability, want["probability"], rtol=0, atol=1e-8)
    np.testing.assert_array_equal(got.decision, want["decision"])
    np.testing.assert_array_equal(got.hypotheses, want["tracks"])
    # Alone (the evaluation runs the punch in a recognizer of its own), the punch is recognized; beside
    # whole-body robot primitives it is not (docs/recognition.md, known gaps).
    alone = TrackingRecognizer([punch])
    x = columns(alone, q)
    got = alone.batch(x, t)
    want = ReferenceTracker(alone.filters[0].model, prune=True).run(alone.filters[0].model.body.frame_columns(x), t)
    np.testing.assert_allclose(got.probability, want["probability"], rtol=0, atol=1e-8)
    assert got.decision[:, 0].any() and not got.decision[:, 0].all()


# ---------------------------------------------------------------------------------- behaviours
def test_a_held_guard_is_accepted_by_no_classifier(rec):
    q, t, _ = body_stream([], [Step("hold", 10.0)])
    out = rec.batch(columns(rec, q), t)
    assert not out.decision[15:].any(), f"accepted at {np.argwhere(out.decision)[:3]}"
    # with 1° of joint noise, a rare frame looks like the first millimetres of a strike
    x = q + math.radians(1.0) * np.random.default_rng(1).standard_normal(q.shape)
    out = rec.batch(columns(rec, x), t)
    assert out.decision[15:].mean() <= 0.005, out.decision[15:].mean()


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("phase", [0.3, 0.6, 0.9])
def test_a_held_mid_movement_posture_is_rejected_after_150_ms(prims, rec, name, phase):
    i = NAMES.index(name)
    d = mid_duration(prims[i])
    q, t, _ = body_stream(prims, [Step("hold", 0.5), Step("move", d, i, centre(prims[i]), phase=phase),
                                  Step("hold", 1.0)])
    out = rec.batch(columns(rec, q), t)
    held = int(round((0.5 + d * phase) * RATE)) + 1  # first frame of the hold
    assert not out.decision[held + 15:].any(), f"accepted {out.decision[held + 15:].sum()} held frames"
    if phase >= 0.6:  # while it moved, it was recognized
        assert out.decision[held - 10: held, i].all()


def test_the_other_arm_striking_is_not_a_strike_of_this_arm(prims, rec):
    left = [NAMES.index(n) for n in ("jab", "hook", "shield")]
    right = [NAMES.index(n) for n in ("elbow", "uppercut")]
    for mover, idle in ((right, left), (left, right)):
        for i in mover:
            q, t, labels = body_stream(prims, [Step("hold", 0.4), Step("move", mid_duration(prims[i]), i,
                                                                   centre(prims[i])), Step("goto", 0.6)])
            out = rec.batch(columns(rec, q), t)
            assert not out.decision[:, idle].any(), f"{NAMES[i]} accepted by {np.flatnonzero(out.decision.any(0))}"
            mine = (labels == i) & ~onset_mask(labels)
            assert out.decision[mine, i].mean() >= 0.97


@pytest.mark.parametrize("name", NAMES)
def test_a_movement_played_backwards_is_rejected(prims, rec, name):
    i = NAMES.index(name)
    p = prims[i]
    d = mid_duration(p)
    index = {n: k for k, n in enumerate(ares.DOF_NAMES)}
    end = body_stream(prims, [Step("move", d, i, centre(p))])[0][-1]  # the movement's end posture
    q, t, _ = body_stream(prims, [Step("hold", 0.4), Step("goto", 0.6, target=tuple(end)), Step("hold", 0.2),
                                  Step("reverse", d, i, centre(p)), Step("hold", 0.3)])
    out = rec.batch(columns(rec, q), t)
    reverse = slice(int(round(1.2 * RATE)) + 1, int(round((1.2 + d) * RATE)) + 1)
    rejected = ~out.decision[reverse].any(axis=1)
    assert rejected.mean() >= 0.95, f"{name} backwards: {rejected.mean():.2f} rejected"
    assert index  # (the posture above is a full joint vector)


def _instances(prims, seed: int, count: int = 10):
    rng = np.random.default_rng(seed)
    steps, truth = [Step("hold", 0.5)], []
    for _ in range(count):
        i = int(rng.integers(len(prims)))
        p = prims[i]
        a = tuple(random_adverbs(p, rng))
        d = float(rng.uniform(p.durations.min(), p.durations.max()))
        steps += [Step("move", d, i, a), Step("goto", float(rng.uniform(0.5, 0.9))),
                  Step("hold", float(rng.uniform(0.15, 0.6)))]
        truth.append((i, a, d))
    return steps, truth


@pytest.mark.parametrize("noise", [0.0, 1.0])
def test_instances_are_recognized_with_their_mixing_parameters_and_duration(prims, rec, noise):
    steps, truth = _instances(prims, seed=11)
    q, t, labels = body_stream(prims, steps)
    if noise:
        q = q + math.radians(noise) * np.random.default_rng(5).standard_normal(q.shape)
    out = rec.batch(columns(rec, q), t)
    target = np.zeros(out.decision.shape, dtype=bool)
    for i in range(len(prims)):
        target[:, i] = labels == i
    right = (out.decision == target).all(axis=1)
    after = ~onset_mask(labels)
    assert right[after].mean() >= (0.995 if not noise else 0.98), f"noise {noise}: {right[after].mean():.4f}"
    if noise:
        return
    starts = np.flatnonzero((labels >= 0) & np.r_[True, labels[1:] != labels[:-1]])
    for (i, a, d), s in zip(truth, starts):
        mid = s + int(0.8 * d * RATE)
        assert abs(out.duration[mid, i] - d) <= 0.03 * d, (NAMES[i], out.duration[mid, i], d)
        box = prims[i].exemplar_adverbs
        span = np.where(box.max(0) > box.min(0), box.max(0) - box.min(0), 1.0)
        err = np.abs(out.mixing[mid, i, :3] - np.array(a)) / span
        assert err[box.max(0) > box.min(0)].max() <= 0.25, (NAMES[i], out.mixing[mid, i], a)
        assert abs(out.phase[mid, i] - 0.8) <= 0.05


def test_independent_classifiers_decide_alone(prims):
    independent = TrackingRecognizer(prims[:2], argmax=False, threshold=0.5)
    q, t, labels = body_stream(prims[:2], [Step("hold", 0.4), Step("move", 0.4, 0, centre(prims[0])),
                                           Step("goto", 0.6)])
    out = independent.batch(columns(independent, q), t)
    np.testing.assert_array_equal(out.decision, out.probability > 0.5)
    assert out.decision[(labels == 0) & ~onset_mask(labels), 0].mean() >= 0.97


# ---------------------------------------------------------------------------------- interface
def test_default_model_and_registry(prims):
    assert DEFAULT_MODEL == "tracking" and "tracking" in MODELS and "paper" in MODELS
    r = make_recognizer(DEFAULT_MODEL, prims, n=2)
    assert r.model == "tracking" and r.primitives == NAMES
    assert set(r.dof_names) >= {d for p in prims for d in p.dofs}
    assert all(d in ares.DOF_NAMES for d in r.dof_names)
    assert set(IMPROVEMENTS) <= set(TrackingOptions.__dataclass_fields__)


def test_push_equals_batch_and_blocks_continue_a_stream(prims, rec):
    steps, _ = _instances(prims, seed=2, count=3)
    q, t, _ = body_stream(prims, steps)
    x = columns(rec, q)
    whole = rec.batch(x, t)
    state = rec.new_stream()
    pushed = [rec.push(state, row, ti).probability.copy() for row, ti in zip(x, t)]
    np.testing.assert_array_equal(np.array(pushed), whole.probability)
    state = rec.new_stream()
    parts = [rec.batch(x[a:b], t[a:b], state) for a, b in ((0, 50), (50, 133), (133, len(t)))]
    np.testing.assert_array_equal(np.vstack([p.probability for p in parts]), whole.probability)
    rec.reset(state)
    assert state.frames == 0
    np.testing.assert_array_equal(rec.batch(x[:20], t[:20], state).probability, whole.probability[:20])


def test_bad_input_fails_clearly_and_leaves_the_stream_alone(prims, rec):
    q, t, _ = body_stream([], [Step("hold", 0.2)])
    x = columns(rec, q)
    state = rec.new_stream()
    rec.batch(x[:5], t[:5], state)
    with pytest.raises(RecognitionInputError, match="shape"):
        rec.batch(x[:, :-1], t, state)
    with pytest.raises(RecognitionInputError, match="shape"):
        rec.push(state, x[0, :-1], 1.0)
    bad = x[6].copy()
    bad[3] = np.nan
    with pytest.raises(RecognitionInputError, match=f"column 3 \\({rec.dof_names[3]}\\)"):
        rec.push(state, bad, t[6])
    with pytest.raises(RecognitionInputError, match="earlier"):
        rec.push(state, x[6], t[2])
    with pytest.raises(RecognitionInputError, match="go back"):
        rec.batch(x[6:8], t[1:3], state)
    assert state.frames == 5
    np.testing.assert_array_equal(rec.batch(x[5:], t[5:], state).probability,
                                  rec.batch(x, t).probability[5:])
    with pytest.raises(ValueError, match="another recognizer"):
        TrackingRecognizer(prims[:1]).batch(x[:, :48], t, state)
    with pytest.raises(TypeError, match="unknown tracking option"):
        TrackingRecognizer(prims, no_such_option=1)
    with pytest.raises(ValueError, match="hold_tolerance_deg"):
        TrackingRecognizer(prims, hold_tolerance_deg=-1.0)
    with pytest.raises(ValueError, match="bias"):
        TrackingRecognizer(prims, bias=(1.0,))


def test_templates_reproduce_the_mixture_space_and_reload_from_the_cache(prims, tmp_path):
    from shared import rbf
    from shared.robot import Robot

    p = prims[0]
    limits = Robot.load().limits[select_columns(p.dofs, ares.DOF_NAMES)]
    settings = TemplateSettings()
    tpl = build_templates(p, limits, settings)
    rng = np.random.default_rng(0)
    phases = np.linspace(0.0, 1.0, settings.phase_points)
    k = tpl.components
    worst = 0.0
    for _ in range(20):
        a = random_adverbs(p, rng)
        coeffs, _ = p.variation(a)
        q = np.clip(rbf.evaluate(coeffs, phases), limits[:, 0], limits[:, 1])
        flat = (q - tpl.table[:, :, 0]).ravel()
        basis = tpl.table[:, :, 1: 1 + k].reshape(-1, k)
        c, *_ = np.linalg.lstsq(basis, flat, rcond=None)
        worst = max(worst, float(np.abs(flat - basis @ c).max()))
    assert worst < math.radians(0.5), math.degrees(worst)
    assert tpl.explained > 0.999
    first = load_or_build(p, limits, settings, cache_dir=tmp_path)
    again = load_or_build(p, limits, settings, cache_dir=tmp_path)
    np.testing.assert_array_equal(first.table, again.table)
    (next(tmp_path.glob("*.npz"))).write_bytes(b"not an npz")  # a corrupt cache file is rebuilt
    np.testing.assert_array_equal(load_or_build(p, limits, settings, cache_dir=tmp_path).table, first.table)


# ---------------------------------------------------------------------------------- people
def test_the_reach_features_are_the_fist_distance_and_height_and_the_elbow():
    from shared.recognition.features import ArmFeatures

    q = np.random.default_rng(3).uniform(-1.0, 1.0, (20, 12))
    position, reach = ArmFeatures.load("r"), ArmFeatures.load("r", "reach")
    assert position.kind == "position" and reach.names == ("r_reach", "r_fist_z", "r_elbow_flex")
    p, r = position(q), reach(q)
    np.testing.assert_allclose(r[:, 0], np.linalg.norm(p[:, :3], axis=1), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(r[:, 1:], p[:, 2:])
    with pytest.raises(ValueError, match="feature kind"):
        ArmFeatures.load("r", "speed")
    with pytest.raises(ValueError, match="people_features"):
        TrackingOptions(people_features="speed")
    with pytest.raises(ValueError, match="people_duration_factor"):
        TrackingOptions(people_duration_factor=0.5)
    # the option reaches the model: three feature columns, a duration prior twice as wide each way
    punch = Primitive.load(PRIMITIVES_DIR / "segments" / "punch.primitive.json")
    wide = TrackingRecognizer([punch], people_features="reach", people_duration_factor=2.0).filters[0].model
    assert wide.body.dof_names == ("punch:r_reach", "punch:r_fist_z", "punch:r_elbow_flex")
    base = TrackingRecognizer([punch]).filters[0].model
    assert len(base.body.dof_names) == 4
    assert wide.prims[0].rate_hi - wide.prims[0].rate_lo == pytest.approx(
        base.prims[0].rate_hi - base.prims[0].rate_lo + 2 * math.log(2.0))


@pytest.mark.parametrize("options", [{}, {"people_features": "reach", "people_duration_factor": 2.0}])
def test_a_punch_of_an_actor_left_out_of_the_fit(rec, options):
    """The punch fitted from the other actors' strikes (the evaluation's ``actors`` source) finds the
    held-out Bandai-Namco actor's right punches (measured 0.74 of the punch frames of this clip;
    0.88 over both clips, either hand, in ``ares eval --punch actors``; 1.00 with the reach features
    and the wider duration prior), and the robot's five do not take them for their own strikes."""
    from tests.conftest import mocap_path

    from shared.evaluation.punch import actors_punch
    from shared.mocap import read_motion
    from shared.mocap.retarget import retarget
    from shared.mocap.segments import SegmentFile, mirror_q

    clip = mocap_path("bandai-namco-1/dataset-1_punch_normal_002.bvh")
    primitive, trained_on = actors_punch("bandai-namco")
    assert "bandai-namco" not in trained_on and len(trained_on) == 3
    punch = TrackingRecognizer([primitive], **options)
    assert punch.filters[0].model.prims[0].people  # seen through the arm features
    result = retarget(read_motion(clip))
    segments = SegmentFile.load(PRIMITIVES_DIR / "segments" / "human_strikes" / "dataset-1_punch_normal_002.json")
    labels = np.zeros(len(result.times), dtype=bool)
    first = read_motion(clip).first_frame
    for seg in segments.segments:
        labels[seg.start - first: seg.end - first + 1] = True
    out = punch.batch(columns(punch, result.q), result.times)
    mirrored = punch.batch(columns(punch, mirror_q(result.q)), result.times)
    recall = (out.decision | mirrored.decision)[labels, 0].mean()  # either hand, as the evaluation
    assert recall >= 0.7, recall
    robot = rec.batch(columns(rec, result.q), result.times)
    assert not robot.decision.any()


# ----------------------------------------------------------------------------- commands arriving late
def _perform(requests, command_delay=None):
    from services.controller.main import ControllerConfig, build_controller
    from shared.control.lockstep import LockstepRobot

    robot = LockstepRobot(build_controller(ControllerConfig(max_queue=len(requests) + 1)), command_delay=command_delay)
    for r in requests:
        assert robot.submit(r).accepted
    robot.run_until_idle(max_s=60.0)
    robot.run(0.3)
    return robot


def test_a_robot_whose_commands_arrive_late_is_recognized_with_a_tick_of_timing_jitter(prims):
    """The controller stalling 1-4 ticks, 20 times a second (real-time pace under load): the servos
    hold old targets and the arm falls degrees behind its plan, yet with one control tick of timing
    jitter the movements are recognized."""
    rec = TrackingRecognizer(prims, timing_jitter_s=0.01)
    from shared.control.lockstep import stall_delays
    from shared.evaluation.ares_dataset import AresSpec, plan_requests
    from shared.evaluation.labels import movements_from_events, onset_mask as first_100_ms

    requests = plan_requests(AresSpec(seed=0, movements=10))
    lagged = _perform(requests, stall_delays(20.0, 4, seed=100))
    on_time = _perform(requests)
    n = min(len(lagged.times), len(on_time.times))
    assert np.degrees(np.abs(lagged.frames[:n] - on_time.frames[:n]).max()) > 5.0  # the lag is real
    out = rec.batch(columns(rec, lagged.frames), lagged.times, rec.new_stream())
    movements = movements_from_events(lagged.events)
    onset = first_100_ms(lagged.times, movements)
    recalled, own, others = 0, [], []
    for m in movements:
        inside = (lagged.times >= m.start - 1e-6) & (lagged.times <= m.end + 1e-6)
        k = rec.primitives.index(m.label)
        hit = out.decision[inside & ~onset, k]
        own.append(hit)
        recalled += hit.mean() >= 0.9
    outside = np.ones(len(lagged.times), bool)
    for m in movements:
        outside &= ~((lagged.times >= m.start - 1e-6) & (lagged.times <= m.end + 1e-6))
    assert np.concatenate(own).mean() >= 0.85
    assert recalled >= 8, f"{recalled} of {len(movements)} movements recalled on ≥ 90 % of their frames"
    assert out.decision[outside].mean() <= 0.005


def test_commands_on_time_leave_the_lockstep_robot_as_it_was():
    from shared.control.lockstep import stall_delays
    from shared.evaluation.ares_dataset import AresSpec, plan_requests

    requests = plan_requests(AresSpec(seed=1, movements=1))
    a, b = _perform(requests), _perform(requests, lambda i: 0)
    assert np.array_equal(a.frames, b.frames)
    d1, d2 = stall_delays(10.0, 4, seed=3), stall_delays(10.0, 4, seed=3)
    seq = [d1(i) for i in range(500)]
    assert seq == [d2(i) for i in range(500)] and max(seq) <= 4 and 0 < sum(s > 0 for s in seq) < 250
    with pytest.raises(ValueError):
        stall_delays(200.0, 4, seed=0)


def test_an_absurd_value_gives_non_finite_results_not_a_crash(rec):
    """1e300 rad (beyond the codec's limit, so only from a caller that skips it) once made
    ``int()`` of a non-finite context width overflow inside the kernel; now the results say NaN
    (what the classifier service resets a stream on) in batch and push alike."""
    q, t, _ = body_stream([], [Step("hold", 0.2)])
    x = columns(rec, q)
    x[5, 10] = 1e300
    out = rec.batch(x, t)
    assert np.isfinite(out.log_likelihood_ratio[:5]).all() and not np.isfinite(out.log_likelihood_ratio[5]).all()
    state = rec.new_stream()
    results = [rec.push(state, np.ascontiguousarray(x[i]), t[i]).log_likelihood_ratio.copy() for i in range(len(t))]
    assert np.isfinite(results[4]).all() and not np.isfinite(results[5]).all()
