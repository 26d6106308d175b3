"""The controller's pure modules on the real Ares model: posture, IK, playback timing,
arbitration, director validation, and the composed controller ticked on a sim clock."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from shared import ares, rbf
from shared.codec import encode_message
from shared.control.arbitration import MotorController
from shared.control.controller import Controller
from shared.control.ik import Task, solve_ik
from shared.control.playback import Movement
from shared.control.posture import DefensivePosture, Posture
from shared.control.primitive_module import PlanSettings, PrimitiveModule
from shared.control.profiles import min_jerk, min_jerk_rate
from shared.messages import PerformRequest
from shared.primitive import Primitive
from shared.robot import Robot

REPO = Path(__file__).resolve().parents[2]
PRIMS = REPO / "models" / "primitives"
NAMES = ("jab", "hook", "elbow", "shield", "uppercut")


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load()


@pytest.fixture(scope="module")
def guard() -> Posture:
    return Posture.load(PRIMS / "guard.json")


@pytest.fixture(scope="module")
def primitives() -> dict[str, Primitive]:
    return {n: Primitive.load(PRIMS / f"{n}.json") for n in NAMES}


def make_controller(robot, guard, primitives, max_queue=4, lookahead_s=0.0) -> Controller:
    q_guard = guard.vector(ares.DOF_NAMES)
    settings = PlanSettings(lookahead_s=lookahead_s)
    modules = {n: PrimitiveModule(p, q_guard, ares.DOF_NAMES, robot=robot, settings=settings)
               for n, p in primitives.items()}
    defensive = DefensivePosture(q_guard, guard.tolerance_rad, guard.mask(ares.DOF_NAMES))
    return Controller(modules, defensive, ares.DOF_COUNT, max_queue=max_queue)


# ----------------------------------------------------------------------------- primitive files
def _author():
    sys.path.insert(0, str(PRIMS))
    try:
        import author
    finally:
        sys.path.remove(str(PRIMS))
    return author


def _copy_committed(tmp_path: Path, edit_jab=None) -> Path:
    """Every committed primitive file and the guard copied into tmp_path, jab's JSON passed
    through ``edit_jab``."""
    for path in PRIMS.glob("*.json"):
        data = json.loads(path.read_text())
        if path.name == "jab.json" and edit_jab is not None:
            edit_jab(data)
        (tmp_path / path.name).write_text(json.dumps(data, indent=1))
    return tmp_path


@pytest.mark.regenerates
def test_author_check_passes_on_the_committed_files_even_with_other_coefficients(tmp_path, capsys):
    """``author.py --check`` regenerates everything (the guard and all five primitives) and
    compares dense trajectories, not coefficients: the committed files pass, the jab even with
    every coefficient row moved along the basis's weakest direction (by up to 0.034, the kind of
    change another CPU's BLAS makes; the angles move by < 3e-11 rad)."""
    t = np.linspace(0.0, 1.0, 401)
    weakest = np.linalg.svd(rbf.basis_matrix(t, 25))[2][-1]  # unit vector, max |X v| ≈ 9e-11

    def move_coefficients(data):
        for ex in data["exemplars"]:
            ex["coefficients"] = (np.array(ex["coefficients"]) + 0.3 * weakest).tolist()

    out = _copy_committed(tmp_path, move_coefficients)
    assert Primitive.load(out / "jab.json").content_hash != Primitive.load(PRIMS / "jab.json").content_hash
    assert _author().main(["--check", "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.count("RBF fit MSE") == 45  # each exemplar's fit error is printed
    assert "primitive files are up to date" in printed


@pytest.mark.regenerates
def test_author_check_fails_on_a_perturbed_file(tmp_path, capsys):
    """A 2e-6 rad shift of one DOF in one exemplar (twice the tolerance), a duration changed by
    1 ms and a guard angle moved by 1e-5 rad: ``--check`` exits 1 and names each of them."""
    elbow = json.loads((PRIMS / "jab.json").read_text())["dofs"].index("l_elbow_z")

    def perturb(data):
        row = data["exemplars"][4]["coefficients"][elbow]
        data["exemplars"][4]["coefficients"][elbow] = [c + 2e-6 for c in row]  # rows of X sum to 1
        data["exemplars"][7]["duration_s"] += 0.001

    out = _copy_committed(tmp_path, perturb)
    guard = json.loads((out / "guard.json").read_text())
    guard["joints"]["l_shoulder_x"] += 1e-5
    (out / "guard.json").write_text(json.dumps(guard))
    assert _author().main(["--check", "--only", "jab", "--output", str(out)]) == 1
    err = capsys.readouterr().err
    assert "exemplars.4: joint angles differ by up to 2.00e-06 rad > 1e-06 (l_elbow_z" in err
    assert "exemplars.7.duration_s" in err
    assert "joints.l_shoulder_x" in err and "stale: guard.json, jab.json" in err


def test_author_fails_loudly_when_a_keyframe_solve_hits_its_cap(robot, guard, monkeypatch):
    """A capped solve would depend on where its iterations happened to be: authoring refuses it."""
    author = _author()
    monkeypatch.setattr(author, "IK_ITERATIONS", 3)
    with pytest.raises(author.AuthoringError, match=r"^jab target \[0\.56, 0\.08, 1\.36\]: strike keyframe: "
                                                    r"IK did not converge in 3 iterations"):
        author.author_primitive(robot, author.TECHNIQUES[0], guard.vector(ares.DOF_NAMES), log=lambda line: None)
    assert author.main(["--check", "--only", "jab", "--output", "/nonexistent"]) == 2  # the guard's solve, named


@pytest.mark.parametrize("name", NAMES)
def test_primitive_exemplars(name, primitives, guard, robot):
    """9 exemplars on a 3×3 grid from the guard; ~12 DOF; 0.3–0.8 s; fit ≤ 1e-6 rad²; ends at the target."""
    p = primitives[name]
    assert len(p.exemplars) == 9 and p.rbf_count == 25 and 10 <= len(p.dofs) <= 14
    pts = p.exemplar_adverbs
    assert [len(set(np.round(pts[:, a], 6))) for a in range(3)] == [1, 3, 3]  # depth × lateral 3 × height 3
    q_guard = guard.vector(ares.DOF_NAMES)
    idx = robot.dof_indices(p.dofs)
    for i, ex in enumerate(p.exemplars):
        assert 0.3 <= ex.duration_s <= 0.8
        fit = p.exemplar_trajectory(i, np.linspace(0, 1, 101))
        assert np.all(np.isfinite(fit))
        start = p.exemplar_trajectory(i, np.array([0.0]))[0]
        assert np.max(np.abs(start - q_guard[idx])) < 1e-4  # starts from the guard (RBF fit error ≪ 0.05 rad tolerance)
        q = q_guard.copy()
        q[idx] = p.exemplar_trajectory(i, np.array([1.0]))[0]
        # keyframe IK trades a little reach for 2 cm of clearance from the body (see author.py)
        assert np.linalg.norm(robot.site_position(p.effector, q) - np.array(ex.adverbs)) < 0.02
        assert robot.within_limits(q, tol=1e-6).all()
    # precondition = the guard posture file
    assert p.precondition.posture == "guard"
    assert all(abs(v - guard.joints[k]) < 1e-9 for k, v in p.precondition.joints.items())


@pytest.mark.parametrize("name", NAMES)
def test_speed_is_bell_shaped(name, primitives, robot, guard):
    """Effector speed ≈ 0 at both ends and peaks in the middle part of the movement."""
    p = primitives[name]
    t = np.linspace(0, 1, 101)
    q = np.tile(guard.vector(ares.DOF_NAMES), (t.size, 1))
    q[:, robot.dof_indices(p.dofs)] = p.trajectory(p.exemplar_adverbs[4], t)
    pts = np.array([robot.site_position(p.effector, qi) for qi in q])
    speed = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    peak = int(np.argmax(speed))
    assert 15 <= peak <= 85
    assert speed[0] < 0.05 * speed.max() and speed[-1] < 0.05 * speed.max()


def test_technique_shapes(primitives, robot, guard):
    q_guard = guard.vector(ares.DOF_NAMES)

    def sites(name, adverbs, site, t):
        p = primitives[name]
        q = np.tile(q_guard, (len(t), 1))
        q[:, robot.dof_indices(p.dofs)] = p.trajectory(adverbs, np.asarray(t))
        return np.array([robot.site_position(site, qi) for qi in q])

    t = np.linspace(0, 1, 21)
    mid = primitives["uppercut"].exemplar_adverbs[4]
    fist = sites("uppercut", mid, "r_fist", t)
    assert fist[:, 2].min() < fist[0, 2] - 0.08  # drops low first, then rises to the target
    hook = primitives["hook"].exemplar_adverbs[4]
    elbow, fist = sites("hook", hook, "l_elbow", [1.0])[0], sites("hook", hook, "l_fist", [1.0])[0]
    assert abs(elbow[2] - fist[2]) < 0.12  # elbow raised near fist height
    path = sites("hook", hook, "l_fist", t)
    assert path[:, 1].max() > path[0, 1] + 0.05  # swings out to the side: an arc, not a straight line
    jab = primitives["jab"]
    q = q_guard.copy()
    q[robot.dof_indices(jab.dofs)] = jab.trajectory(jab.exemplar_adverbs[4], np.array([1.0]))[0]
    assert abs(q[robot.dof_index("l_elbow_z")]) < 0.5  # nearly straight arm at the end


# ----------------------------------------------------------------------------- small modules
def test_min_jerk_profile():
    s = np.linspace(0, 1, 11)
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0 and np.all(np.diff(min_jerk(s)) > 0)
    assert min_jerk_rate(0.5) == pytest.approx(1.875)


def test_ik_reaches_and_respects_limits(robot, guard):
    q0 = guard.vector(ares.DOF_NAMES)
    idx = robot.dof_indices([f"l_{j}_{a}" for j in ("shoulder", "elbow", "wrist") for a in "xyz"])
    target = np.array([0.5, 0.15, 1.45])
    res = solve_ik(robot, q0, idx, [Task("l_fist", target)], limits=robot.limits, regularization=1e-6, iterations=100)
    assert res.error_m < 1e-3
    assert robot.within_limits(res.q, tol=1e-9).all()
    untouched = np.setdiff1d(np.arange(ares.DOF_COUNT), idx)
    assert np.array_equal(res.q[untouched], q0[untouched])


class _SineArm:
    """A 1-DOF 'arm' whose tip moves along x as sin(q): a target at x = 1.2 is out of reach and
    the Gauss–Newton step from q = 1.4 overshoots far past the best posture (q = π/2)."""

    def site_position(self, site, q):
        return np.array([np.sin(q[0]), 0.0, 0.0])

    def site_jacobian(self, site, q):
        return np.array([[np.cos(q[0])], [0.0], [0.0]])


def _sine_objective(q: float) -> float:
    return (1.2 - np.sin(q)) ** 2


def test_ik_rejects_a_step_that_does_not_lower_the_objective():
    arm, task = _SineArm(), [Task("tip", np.array([1.2, 0.0, 0.0]))]
    q0 = np.array([1.4])
    start = _sine_objective(1.4)
    # the undamped step from 1.4 lands near 2.66, where the tip is much further from the target
    assert _sine_objective(1.4 + (1.2 - np.sin(1.4)) / np.cos(1.4)) > 4 * start
    one = solve_ik(arm, q0, [0], task, regularization=0.0, max_step_rad=10.0, iterations=1, tol_m=None)
    assert one.rejected >= 1 and one.iterations == 1
    assert one.objective < start and 1.4 < one.q[0] < 1.8
    objectives = [solve_ik(arm, q0, [0], task, regularization=0.0, max_step_rad=10.0, iterations=i, tol_m=None).objective
                  for i in range(1, 30)]
    assert all(b <= a for a, b in zip(objectives, objectives[1:]))  # never worse than the last accepted point
    done = solve_ik(arm, q0, [0], task, regularization=0.0, max_step_rad=10.0, iterations=200, tol_m=None)
    assert done.converged and done.status == "stationary" and abs(done.q[0] - np.pi / 2) < 1e-4


def test_ik_reports_whether_it_converged(robot, guard):
    q0 = guard.vector(ares.DOF_NAMES)
    idx = robot.dof_indices([f"l_{j}_{a}" for j in ("shoulder", "elbow", "wrist") for a in "xyz"])
    tasks = [Task("l_fist", np.array([0.5, 0.15, 1.45]))]
    capped = solve_ik(robot, q0, idx, tasks, limits=robot.limits, iterations=1)
    assert not capped.converged and capped.status == "cap" and capped.iterations == 1
    reached = solve_ik(robot, q0, idx, tasks, limits=robot.limits, iterations=100, tol_m=1e-3, regularization=1e-6)
    assert reached.converged and reached.status == "reached" and reached.error_m < 1e-3
    # an unreachable goal (the arm stretched a metre short; Gauss–Newton crawls there, measured
    # 1,015 linearizations): no tolerance can be met, the solve stops on relative progress
    far = [Task("l_fist", np.array([1.5, 0.15, 1.45]))]
    stuck = solve_ik(robot, q0, idx, far, limits=robot.limits, iterations=3000, tol_m=None)
    assert stuck.converged and stuck.status == "stationary" and stuck.error_m > 0.5
    assert not solve_ik(robot, q0, idx, far, limits=robot.limits, iterations=100).converged
    with pytest.raises(ValueError, match="min_damping"):
        solve_ik(robot, q0, idx, tasks, damping=1e-4, min_damping=1e-3)


def test_ik_arithmetic_does_not_depend_on_numpy_or_blas_code_paths(robot, guard, tmp_path):
    """The same keyframe solve in a child process on the forced AVX2 kernels (tests/cpu_paths.py)
    gives bitwise the same joint angles: its sums go through fixed-order loops, not BLAS."""
    import subprocess

    from tests.cpu_paths import forced_avx2_env

    script = tmp_path / "solve.py"
    script.write_text(
        "import sys, numpy as np\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from shared import ares\n"
        "from shared.control.ik import Task, solve_ik\n"
        "from shared.control.posture import Posture\n"
        "from shared.robot import Robot\n"
        "robot = Robot.load()\n"
        "q0 = Posture.load().vector(ares.DOF_NAMES)\n"
        "idx = robot.dof_indices([f'l_{j}_{a}' for j in ('clavicle', 'shoulder', 'elbow', 'wrist') for a in 'xz'])\n"
        "r = solve_ik(robot, q0, idx, [Task('l_fist', np.array([0.56, 0.08, 1.36]))], regularization=2e-5,\n"
        "             limits=robot.limits, iterations=3000, tol_m=None)\n"
        "print(r.status, r.iterations, r.q[idx].tobytes().hex())\n")
    env = {**os.environ, **forced_avx2_env()}
    child = subprocess.run([sys.executable, str(script), str(REPO)], env=env, capture_output=True, text=True, check=True)
    here = subprocess.run([sys.executable, str(script), str(REPO)], capture_output=True, text=True, check=True)
    assert child.stdout.split()[0] == "stationary" and child.stdout == here.stdout


def test_arbitration_priority_per_dof():
    motor = MotorController(5)
    assert motor.resolve() == (None, {})
    motor.offer("base", 0, np.zeros(5))
    motor.offer("high", 10, np.array([7.0, 8.0]), index=np.array([1, 3]))
    motor.offer("mid", 5, np.array([1.0, 2.0]), index=np.array([3, 4]))
    q, won = motor.resolve()
    assert q.tolist() == [0, 7, 0, 8, 2] and won == {"base": 2, "mid": 1, "high": 2}
    motor.offer("high", 10, np.array([9.0]), index=np.array([0]))
    assert motor.resolve()[0].tolist() == [9, 7, 0, 8, 2]  # others keep their last value
    with pytest.raises(ValueError, match="non-finite"):
        motor.offer("bad", 1, np.array([np.nan]), index=np.array([0]))


def test_movement_runs_exactly_its_duration():
    coeffs = rbf.fit_coefficients(np.linspace(0, 1, 50), np.linspace(0, 1, 50)[:, None] * np.array([1.0, -2.0]))
    mv = Movement("m", "x", np.array([0, 1]), coeffs, duration_s=0.37, start_time=1.23)
    stamps = 1.23 + 0.01 * np.arange(60)
    end = next(t for t in stamps if mv.is_finished(t))
    assert abs((end - 1.23) - 0.37) < 0.01 + 1e-9
    assert np.allclose(mv.positions(1.23), [0, 0], atol=1e-5) and np.allclose(mv.positions(end), [1, -2], atol=1e-5)


def test_defensive_posture_engage_and_achieve():
    guard = np.array([1.0, -0.5, 0.0])
    dp = DefensivePosture(guard, 0.05, np.array([True, True, False]), max_speed_rad_s=2.0, min_return_s=0.2)
    duration = dp.engage(0.0, np.zeros(3))
    assert duration == pytest.approx(max(0.2, 1.875 * 1.0 / 2.0))
    assert np.allclose(dp.command(0.0), 0) and np.allclose(dp.command(duration), guard)
    assert not dp.observe(duration / 2, dp.command(duration / 2))  # halfway: not achieved
    assert dp.observe(duration, np.array([1.04, -0.46, 9.0]))  # within tolerance on listed DOFs
    assert dp.achieved
    assert dp.observe(duration + 0.1, np.array([1.2, -0.5, 0.0])) and not dp.achieved  # lost


# ----------------------------------------------------------------------------- planning
def test_target_plan_refines_to_within_2cm(robot, guard, primitives):
    q_guard = guard.vector(ares.DOF_NAMES)
    module = PrimitiveModule(primitives["jab"], q_guard, ares.DOF_NAMES, robot=robot)
    rng = np.random.default_rng(7)
    r = primitives["jab"].adverb_ranges
    for _ in range(5):
        target = r[:, 0] + rng.random(3) * (r[:, 1] - r[:, 0])
        plan = module.plan(PerformRequest(primitive="jab", target=target.tolist()))
        mv = module.activate(plan, 0.0, "x")
        q = q_guard.copy()
        q[module.index] = mv.positions(plan.duration_s)
        assert np.linalg.norm(robot.site_position("l_fist", q) - target) < 0.02
        assert plan.predicted_error_m < 0.02


def _reply(ctl, **req):
    return ctl.submit(json.dumps(req).encode()).reply


def test_director_rejections(robot, guard, primitives):
    ctl = make_controller(robot, guard, primitives, max_queue=2)
    cases = [
        (b"", "malformed", "empty"),
        (b"{not json", "malformed", "invalid PerformRequest"),
        (b'{"primitive": "jab", "target": [1, 2]}', "malformed", "target"),
        (b'{"primitive": "jab", "params": [0.5, 0.1, 1.4], "target": [0.5, 0.1, 1.4]}', "malformed", "either"),
        (b'{"primitive": "jab", "params": [0.5]}', "malformed", "3 params"),
        (b'{"primitive": "kick"}', "unknown_primitive", "known: elbow, hook, jab, shield, uppercut"),
        (b'{"primitive": "jab", "target": [0.56, 0.9, 1.45]}', "out_of_range", "target_y"),
        (b'{"primitive": "jab", "duration_s": 0.0}', "bad_duration", "[0.1, 5] s"),
        (b'{"primitive": "jab", "duration_s": 60}', "bad_duration", "outside"),
    ]
    for payload, code, text in cases:
        out = ctl.submit(payload)
        assert not out.reply.accepted and out.reply.code == code, (payload, out.reply)
        assert text in out.reply.reason, (payload, out.reply.reason)
        assert [e.kind for e in out.events] == ["rejected"] and out.events[0].code == code
    # the range is in the reason
    reason = ctl.submit(b'{"primitive": "jab", "target": [0.56, 0.9, 1.45]}').reply.reason
    r = primitives["jab"].adverb_ranges
    assert f"target_y in [{r[1, 0]:.3f}, {r[1, 1]:.3f}] m" in reason
    # queue full (no joint states yet, so nothing starts)
    assert _reply(ctl, primitive="jab").accepted and _reply(ctl, primitive="hook", id="h").accepted
    full = _reply(ctl, primitive="jab")
    assert full.code == "queue_full" and "max 2" in full.reason
    dup = _reply(ctl, primitive="jab", id="h")
    assert dup.code == "malformed" and "already" in dup.reason


def run_sim(ctl: Controller, t_end: float, dt: float = 0.01, state=None, t0: float = 0.0, submit_at=None):
    """Tick the controller with a first-order 'plant' that reaches each command in one tick."""
    q = np.zeros(ares.DOF_COUNT) if state is None else state
    events, submit_at = [], dict(submit_at or {})
    t = t0
    while t < t_end - 1e-12:
        for when in [w for w in submit_at if w <= t + 1e-12]:
            out = ctl.submit(encode_message(submit_at.pop(when)))
            events += out.events
        out = ctl.tick(round(t, 6), q)
        events += out.events
        if out.command is not None:
            q = out.command.copy()
        t += dt
    return q, events


def test_controller_sequence_on_sim_clock(robot, guard, primitives):
    ctl = make_controller(robot, guard, primitives)
    q, events = run_sim(ctl, 2.0)
    assert [e.kind for e in events] == ["posture_achieved"]  # from the T-pose to the guard
    assert ctl.defensive.error(q) < guard.tolerance_rad
    reqs = {2.0: PerformRequest(primitive="jab", id="j1", target=[0.56, 0.1, 1.45], duration_s=0.4),
            2.05: PerformRequest(primitive="hook", id="h1", duration_s=0.5)}
    q, events = run_sim(ctl, 5.0, state=q, t0=2.0, submit_at=reqs)
    kinds = [(e.kind, e.id) for e in events if e.kind != "posture_lost"]
    assert kinds == [("accepted", "j1"), ("started", "j1"), ("accepted", "h1"), ("finished", "j1"),
                     ("posture_achieved", ""), ("started", "h1"), ("finished", "h1"), ("posture_achieved", "")]
    by = {(e.kind, e.id): e for e in events}
    j_start, j_end = by[("started", "j1")], by[("finished", "j1")]
    assert abs(j_end.sim_time - j_start.sim_time - 0.4) <= 0.01 + 1e-9
    h_start = by[("started", "h1")]
    regained = next(e for e in events if e.kind == "posture_achieved")
    assert j_end.sim_time < regained.sim_time <= h_start.sim_time  # waited for the guard
    assert abs(by[("finished", "h1")].sim_time - h_start.sim_time - 0.5) <= 0.01 + 1e-9


def test_rest_s_holds_the_guard_before_starting(robot, guard, primitives):
    """Queued requests with rest_s start that long after the guard is (re)gained, on the sim clock."""
    ctl = make_controller(robot, guard, primitives)
    reqs = {0.0: PerformRequest(primitive="jab", id="a", duration_s=0.4, rest_s=0.3),
            0.01: PerformRequest(primitive="hook", id="b", duration_s=0.5, rest_s=0.75)}
    _, events = run_sim(ctl, 6.0, submit_at=reqs)
    achieved = [e.sim_time for e in events if e.kind == "posture_achieved"]
    started = {e.id: e.sim_time for e in events if e.kind == "started"}
    finished = {e.id: e.sim_time for e in events if e.kind == "finished"}
    assert set(started) == {"a", "b"} and len(achieved) >= 2
    assert abs(started["a"] - (achieved[0] + 0.3)) < 1e-6  # exactly the rest, in ticks
    regained = next(t for t in achieved if t > finished["a"])
    assert abs(started["b"] - (regained + 0.75)) < 1e-6
    # without a rest a request starts on the tick the guard is achieved (the old behaviour)
    ctl = make_controller(robot, guard, primitives)
    _, events = run_sim(ctl, 2.5, submit_at={0.0: PerformRequest(primitive="jab", id="c")})
    first = next(e.sim_time for e in events if e.kind == "posture_achieved")
    assert next(e.sim_time for e in events if e.kind == "started") == first


def test_clock_reset_preempts_once_frames_confirm_it(robot, guard, primitives):
    """A simulator reset (its clock back to 0) preempts the movement, once a run of frames says so."""
    ctl = make_controller(robot, guard, primitives)
    q, _ = run_sim(ctl, 2.0)
    out = ctl.submit(b'{"primitive": "shield", "id": "s"}')
    assert [e.kind for e in out.events] == ["accepted", "started"] and out.command is not None
    ctl.tick(2.01, q)
    outs = [ctl.tick(round(0.01 * k, 6), q) for k in range(ctl.clock.confirm)]
    assert all(o.rejected and o.command is None and not o.events for o in outs[:-1])
    back = outs[-1]
    assert back.rejected is None and [(e.kind, e.id) for e in back.events] == [("preempted", "s")]
    assert "went back" in back.events[0].detail and ctl.active is None


def test_one_stray_stamp_neither_preempts_nor_ends_a_movement(robot, guard, primitives):
    """Finding 3: an old stamp preempted a running jab; a future stamp ended a 3 s jab after 0.51 s."""
    ctl = make_controller(robot, guard, primitives)
    q, _ = run_sim(ctl, 2.0)
    out = ctl.submit(b'{"primitive": "jab", "id": "long", "duration_s": 3.0}')
    assert [e.kind for e in out.events] == ["accepted", "started"]
    t, events = 2.0, []
    for k in range(1, 301):
        t = round(2.0 + 0.01 * k, 6)
        if k in (50, 51, 150):
            stray = ctl.tick(t + 100.0 if k != 150 else 0.25, q)  # far future twice, then long past
            assert stray.rejected and stray.command is None and not stray.events, stray
        out = ctl.tick(t, q)
        assert out.rejected is None
        events += out.events
    ends = [e for e in events if e.kind in ("finished", "preempted", "aborted")]
    assert [(e.kind, e.id) for e in ends] == [("finished", "long")]
    assert abs(ends[0].sim_time - ends[0].start_time - 3.0) <= 0.01 + 1e-9


def test_an_outage_aborts_the_movement_and_expires_the_queue(robot, guard, primitives):
    """Finding 4: with the simulator dead, the movement never ended and requests ran 6-10 s late."""
    ctl = make_controller(robot, guard, primitives)
    now = 100.0
    q = np.zeros(ares.DOF_COUNT)
    for k in range(200):  # 2 s of sim time at 100 Hz, arriving in real time
        out = ctl.tick(round(0.01 * k, 6), q, now=now + 0.01 * k)
        q = out.command if out.command is not None else q
    now += 2.0
    assert ctl.submit(b'{"primitive": "shield", "id": "s"}', now=now).reply.accepted
    assert ctl.submit(b'{"primitive": "jab", "id": "j"}', now=now).reply.accepted and ctl.queue_length == 1
    assert ctl.watchdog(now + 0.2) == []  # a short silence is not an outage
    events = ctl.watchdog(now + ctl.tick_timeout_s + 0.01)
    assert [(e.kind, e.id) for e in events] == [("aborted", "s"), ("expired", "j")]
    assert "no joint_states" in events[0].detail and ctl.active is None and ctl.queue_length == 0
    late = ctl.submit(b'{"primitive": "jab", "id": "late"}', now=now + 1.0)
    assert not late.reply.accepted and late.reply.code == "not_ready" and "no joint_states" in late.reply.reason
    # the simulator is back (its clock restarted): the controller starts over and takes requests again
    back = ctl.tick(0.0, q, now=now + 5.0)
    assert back.rejected is None and not ctl.outage
    assert ctl.submit(b'{"primitive": "jab", "id": "again"}', now=now + 5.0).reply.accepted


def test_requests_before_the_first_tick_expire_if_no_clock_comes(robot, guard, primitives):
    ctl = make_controller(robot, guard, primitives)
    assert ctl.submit(b'{"primitive": "jab", "id": "early"}', now=10.0).reply.accepted
    assert ctl.watchdog(10.0 + ctl.max_wait_s - 0.1) == []
    events = ctl.watchdog(10.0 + ctl.max_wait_s + 0.1)
    assert [(e.kind, e.id) for e in events] == [("expired", "early")] and ctl.queue_length == 0


def test_inverse_dynamics_feedforward(robot, guard):
    """At rest the (gravity-compensated) servo needs no offset; accelerating needs M q̈ / kp."""
    import mujoco

    from shared.control.feedforward import InverseDynamicsFeedforward

    ff = InverseDynamicsFeedforward(robot)
    q = guard.vector(ares.DOF_NAMES)
    zero = np.zeros(ares.DOF_COUNT)
    assert np.allclose(ff(q, zero, zero), q, atol=1e-9)
    qdd = np.zeros(ares.DOF_COUNT)
    qdd[robot.dof_index("l_elbow_z")] = 10.0
    data = mujoco.MjData(ff.model)
    data.qpos[robot.qpos_index] = q
    mujoco.mj_forward(ff.model, data)
    mass = np.zeros((ff.model.nv, ff.model.nv))
    mujoco.mj_fullM(ff.model, data, mass)
    expected = mass[np.ix_(robot.qvel_index, robot.qvel_index)] @ qdd
    assert np.allclose(ff.torques(q, zero, qdd), expected, atol=1e-9)
    u = ff(q, zero, qdd)
    assert np.allclose((u - q) * ff.kp, expected, atol=1e-9)
