"""Prediction (paper §III): the movement fit on exact model trajectories, on the controller's own
plans (depth targets), and on the robot's physical movements (MuJoCo, controller in lockstep),
triggered by the real §V classifiers; the tracker's rules; the imitation planner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared import ares
from shared.control.lockstep import LockstepRobot
from shared.control.posture import Posture
from shared.control.primitive_module import PrimitiveModule
from shared.messages import PerformRequest, Prediction
from shared.prediction.imitation import ImitationPlanner, ImitationSettings, PrimitiveRanges
from shared.prediction.model import FitSettings, MovementFit, MovementModel, PredictionError
from shared.prediction.tracker import Predictor
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.recognition import Classifier
from shared.robot import Robot

NAMES = ("jab", "hook", "elbow", "shield", "uppercut")
RATE = 100.0


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load()


@pytest.fixture(scope="module")
def guard() -> np.ndarray:
    return Posture.load(PRIMITIVES_DIR / "guard.json").vector(ares.DOF_NAMES)


@pytest.fixture(scope="module")
def primitives() -> dict[str, Primitive]:
    return {n: Primitive.load(PRIMITIVES_DIR / f"{n}.json") for n in NAMES}


@pytest.fixture(scope="module")
def models(primitives, robot, guard) -> dict[str, MovementModel]:
    return {n: MovementModel(p, robot=robot, rest=guard) for n, p in primitives.items()}


def sampled(model: MovementModel, fit: MovementFit, t_end: float, pre_s: float = 0.12):
    """Frames of a model movement at 100 Hz from pre_s before its start to t_end."""
    times = np.arange(round((fit.start - pre_s) * RATE), round(t_end * RATE) + 1) / RATE
    return times, model.angles(fit, times)


# ----------------------------------------------------------------------------- exact trajectories
def test_fit_recovers_the_parameters_of_an_exact_interpolated_movement(models):
    """Frames made by the interpolator itself (no offset): adverbs, start and duration come back
    from 60 % of the movement, within 1e-4 of their units."""
    rng = np.random.default_rng(3)
    for name in ("jab", "uppercut"):
        model = models[name]
        interp = model.primitive.interpolator
        for _ in range(3):
            p = interp.lower + rng.random(3) * (interp.upper - interp.lower)
            truth = MovementFit(p, 1.0, float(rng.uniform(0.3, 0.8)), 0.0, 0, 0, np.zeros(len(model.dofs)))
            times, frames = sampled(model, truth, truth.start + 0.6 * truth.duration)
            fit = model.initial_fit(times, frames, onset=truth.start + 0.1 * truth.duration)
            fit = model.refine(times, frames, fit, iterations=20)
            np.testing.assert_allclose(fit.params, p, atol=1e-4)
            assert fit.start == pytest.approx(truth.start, abs=1e-4)
            assert fit.duration == pytest.approx(truth.duration, abs=1e-4)
            assert fit.rms_rad < 1e-5


def test_depth_targets_are_fitted_like_the_controller_plans_them(models, primitives, robot, guard):
    """A target off the exemplars' one depth is planned by the controller with an IK correction;
    from 60 % of the plan the model's depth axis recovers the target's depth within 6 mm, and the
    end position within 3 cm (measured: 2.7, 0.5, 0.1 cm: the first-order depth direction leaves
    part of the refinement's correction out); the optional end offset takes up part of the rest
    (measured 1.4, 0.3, 0.1 cm)."""
    module = PrimitiveModule(primitives["jab"], guard, ares.DOF_NAMES, robot=robot)
    model = models["jab"]
    with_offset = MovementModel(primitives["jab"], robot=robot, rest=guard, settings=FitSettings(end_offset=True))
    assert model.depth_axes == ("target_x",)
    errors = {False: [], True: []}
    for target in ([0.52, 0.12, 1.40], [0.60, 0.20, 1.55], [0.58, 0.09, 1.37]):
        plan = module.plan(PerformRequest(primitive="jab", target=target, duration_s=0.5))
        movement = module.activate(plan, start_time=1.0, movement_id="t")
        times = np.arange(88, 151) / RATE  # 0.12 s of guard, then the whole movement
        frames = np.array([movement.positions(t) for t in times])
        for offset, m in ((False, model), (True, with_offset)):
            fit = m.initial_fit(times[:45], frames[:45], onset=1.05)  # 60 % seen
            fit = m.refine(times[:45], frames[:45], fit, iterations=20)
            assert fit.params[0] == pytest.approx(target[0], abs=0.006)
            q = guard.copy()
            q[module.index] = m.angles(fit, np.array([fit.end_time]))[0]
            errors[offset].append(float(np.linalg.norm(robot.site_position("l_fist", q) - target)))
    assert max(errors[False]) < 0.03 and max(errors[True]) < 0.02, errors
    assert max(errors[True]) < max(errors[False]), errors


def test_bad_input_is_a_clear_error(models):
    model = models["jab"]
    times = np.arange(10) / RATE
    with pytest.raises(PredictionError, match="frames"):
        model.initial_fit(times, np.zeros((10, 3)), onset=0.05)
    frames = np.tile(model.start_posture, (10, 1))
    frames[4, 2] = np.nan
    with pytest.raises(PredictionError, match="non-finite"):
        model.initial_fit(times, frames, onset=0.05)
    with pytest.raises(ValueError):
        FitSettings(min_duration_s=2.0, max_duration_s=1.0)


# ----------------------------------------------------------------------------- the robot, physics on
@pytest.fixture(scope="module")
def performances(primitives):
    """Ten movements of the simulated robot (two per primitive: by target, anywhere in the file's
    range, and by mixing parameters), random durations, with the guard between them."""
    from services.controller.main import ControllerConfig, build_controller

    rng = np.random.default_rng(20261215)
    sim = LockstepRobot(build_controller(ControllerConfig()))
    sim.run_until_idle()
    requests = []
    for i, name in enumerate(NAMES * 2):
        p = primitives[name]
        if i < len(NAMES):
            r = p.adverb_ranges
            kw = {"target": (r[:, 0] + rng.random(3) * (r[:, 1] - r[:, 0])).tolist()}
        else:
            interp = p.interpolator
            kw = {"params": (interp.lower + rng.random(3) * (interp.upper - interp.lower)).tolist()}
        request = PerformRequest(primitive=name, duration_s=round(float(rng.uniform(0.3, 0.8)), 2), id=f"m{i}", **kw)
        sim.run(float(rng.uniform(0.1, 0.3)))
        reply = sim.submit(request)
        assert reply.accepted, reply
        sim.run_until_idle()
        requests.append((request, reply))
    sim.run(0.2)
    return sim, requests


@pytest.fixture(scope="module")
def predicted(performances, primitives, models, robot):
    """The predictor over the recorded frames, triggered by the real classifiers (n = 2)."""
    sim, _ = performances
    times, frames = sim.times, sim.frames
    decisions = {n: Classifier(p, n=2).batch(frames[:, robot.dof_indices(p.dofs)]).decision
                 for n, p in primitives.items()}
    predictor = Predictor(models, robot=robot)
    messages: list[Prediction] = []
    for k, t in enumerate(times):
        messages += predictor.on_frame("robot", "ares", k, t, frames[k])
        for n in NAMES:  # a result follows its frame
            predictor.on_recognition("robot", "ares", n, t, bool(decisions[n][k]))
    return predictor, messages


def movement_truth(sim, rid, effector, robot):
    started, finished = sim.event("started", rid), sim.event("finished", rid)
    k = int(round(finished.sim_time * RATE))
    return started, finished, robot.site_position(effector, sim.frames[k])


def latest(messages, primitive, t, since):
    found = [m for m in messages if m.primitive == primitive and since <= m.stamp <= t + 1e-9]
    return found[-1] if found else None


def test_prediction_improves_as_the_robot_movement_progresses(performances, predicted, primitives, robot):
    sim, requests = performances
    _, messages = predicted
    errors = {15: [], 50: [], 75: [], 90: []}
    for request, _ in requests:
        started, finished, end = movement_truth(sim, request.id, primitives[request.primitive].effector, robot)
        duration = finished.sim_time - started.start_time
        for progress in errors:
            m = latest(messages, request.primitive, started.start_time + progress / 100 * duration,
                       started.start_time - 0.2)
            assert m is not None, (request.id, progress)  # the real classifiers started a track by 15 %
            errors[progress].append(100 * np.linalg.norm(np.array(m.end_position) - end))
    median = {p: float(np.median(e)) for p, e in errors.items()}
    # measured (this data): medians 15 % 0.65 cm, 50 % 0.40, 75 % 0.57, 90 % 0.51; worst at 90 % 1.2 cm
    assert median[50] < median[15] and median[90] < median[15], median
    assert median[50] <= 3.0 and median[75] <= 1.0, median
    assert max(errors[90]) < 1.5, errors[90]


def test_fitted_parameters_recover_the_true_ones(performances, predicted, primitives, robot):
    """Final fits against what the controller did: the interpolated adverbs (reply params), the
    requested depth for target requests, the duration and the start (its events)."""
    sim, requests = performances
    _, messages = predicted
    adverb_err, depth_err, duration_err, start_err = [], [], [], []
    for request, reply in requests:
        started, finished, _ = movement_truth(sim, request.id, primitives[request.primitive].effector, robot)
        finals = [m for m in messages if m.final and m.primitive == request.primitive
                  and started.start_time - 0.2 <= m.stamp <= finished.sim_time + 0.2]
        assert len(finals) == 1, (request.id, [(m.stamp, m.movement) for m in finals])
        final = finals[0]
        adverb_err.append(np.abs(np.array(final.params[1:]) - reply.params[1:]).max())
        if request.target is not None:
            depth_err.append(abs(final.params[0] - request.target[0]))
        duration_err.append(abs(final.duration_s - (finished.sim_time - started.start_time)))
        start_err.append(abs(final.start_time - started.start_time))
    # measured: adverbs 1.0 mm median (12 mm worst: an elbow strike grazing the body), depth 5.0 mm,
    # duration 6.4 ms, start 3.8 ms
    assert np.median(adverb_err) < 0.005 and max(adverb_err) < 0.015, adverb_err
    assert np.median(depth_err) < 0.015, depth_err
    assert np.median(duration_err) < 0.02 and np.median(start_err) < 0.015, (duration_err, start_err)


def test_the_return_to_the_guard_is_not_taken_for_a_movement(performances, predicted):
    """Every final prediction belongs to a performed movement (none to a return or the start-up),
    and the tracks of the other primitives of the same arm were dropped or never started."""
    sim, requests = performances
    _, messages = predicted
    spans = [(sim.event("started", r.id).start_time, sim.event("finished", r.id).sim_time, r.primitive)
             for r, _ in requests]
    for m in (m for m in messages if m.final):
        inside = [s for s in spans if s[0] - 0.05 <= m.start_time <= s[1]]
        assert inside, (m.primitive, m.start_time)
    for start, end, primitive in spans:
        finals = [m for m in messages if m.final and start - 0.1 <= m.start_time <= end]
        best = min(finals, key=lambda m: m.residual_rad)
        assert best.primitive == primitive, [(m.primitive, m.residual_rad) for m in finals]


def test_tracker_rejects_bad_frames_and_restarts_when_time_goes_back(models, robot, guard):
    predictor = Predictor({"jab": models["jab"]}, robot=robot)
    with pytest.raises(PredictionError, match="132 finite"):
        predictor.on_frame("mocap", "x", 0, 0.0, np.zeros(12))
    bad = guard.copy()
    bad[5] = math.inf
    with pytest.raises(PredictionError):
        predictor.on_frame("mocap", "x", 0, 0.0, bad)
    for k in range(5):
        predictor.on_frame("mocap", "x", k, k / RATE, guard)
    assert predictor.streams[("mocap", "x")].buffer.n == 5
    predictor.on_frame("mocap", "x", 5, 0.0, guard)  # a replay starting over
    assert predictor.streams[("mocap", "x")].buffer.n == 1 and predictor.counters["time_backwards"] == 1


# ----------------------------------------------------------------------------- imitation planner
def _final(primitive, rms_deg, start, end=(0.5, 0.1, 1.4), movement=1, duration=0.45):
    return Prediction(source="mocap", stream="copy", primitive=primitive, seq=1, stamp=start + 0.5,
                      params=[0.56, 0.1, 1.4], phase=1.0, residual_rad=math.radians(rms_deg), dofs=["l_elbow_z"],
                      times=[start + duration], positions=[[0.0]], start_time=start, duration_s=duration,
                      effector="l_fist", end_position=list(end), frames=30, movement=movement, final=True)


def test_imitation_takes_the_best_fit_of_a_movement_and_aims_at_its_end():
    planner = ImitationPlanner(ImitationSettings(grace_s=0.1))
    assert not planner.add(_final("jab", 0.4, 1.0).model_copy(update={"final": False}), now=0.0)  # not ended
    assert planner.add(_final("hook", 2.5, 1.0, end=(0.4, 0.0, 1.5)), now=0.0)
    assert planner.add(_final("jab", 0.4, 1.01), now=0.05)
    assert planner.due(now=0.05) == []  # still in the grace period
    [choice] = planner.due(now=0.2)
    assert choice.chosen.primitive == "jab" and len(choice.candidates) == 2
    request = choice.request
    assert request.primitive == "jab" and request.duration_s == pytest.approx(0.45)
    assert request.target == [0.5, 0.1, 1.4] and request.id.startswith("imitate-mocap-copy-1")
    # a late final of the same movement is not imitated twice; a bad fit is not imitated at all
    assert not planner.add(_final("shield", 1.0, 1.02), now=0.3)
    assert planner.add(_final("jab", 4.0, 3.0, movement=2), now=0.3)
    [choice] = planner.due(now=1.0)
    assert choice.request is None and "not imitated" in choice.reason
    # by params; durations outside the controller's range are clipped into it
    by_params = ImitationPlanner(ImitationSettings(by="params", grace_s=0.0))
    by_params.add(_final("jab", 0.4, 5.0, duration=0.05), now=0.0)
    request = by_params.due(now=0.0)[0].request
    assert request.params == [0.56, 0.1, 1.4] and request.duration_s == 0.1 and request.target is None
    # an end seen just outside the performed primitive's range is clipped into it (the file's range)
    ranges = PrimitiveRanges()
    clipped = ImitationPlanner(ImitationSettings(grace_s=0.0), ranges)
    box = ranges("jab")
    clipped.add(_final("jab", 0.4, 7.0, end=(box[0, 1] + 0.01, 0.15, box[2, 0] - 0.005)), now=0.0)
    assert clipped.due(now=0.0)[0].request.target == [box[0, 1], 0.15, box[2, 0]]
    assert ranges("no_such_primitive") is None
