"""Ares's MuJoCo model (models/robots/) and the kinematics API (shared/robot.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from shared import ares
from shared.robot import MODEL_PATH, SITES, Robot, rotation_xyz, unknown_dofs

GENERATOR = Path(__file__).resolve().parents[2] / "models" / "robots" / "generate_ares.py"


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load()


def _generator():
    spec = importlib.util.spec_from_file_location("generate_ares", GENERATOR)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(module)
    return module


def test_committed_xml_matches_generator():
    assert MODEL_PATH.read_text() == _generator().generate(), "run models/robots/generate_ares.py"


def test_132_hinges_in_the_documented_breakdown(robot: Robot):
    m = robot.model
    assert (m.njnt, m.nq, m.nv, m.nu) == (132, 132, 132, 132)
    assert all(m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE for i in range(m.njnt))
    names = tuple(m.joint(i).name for i in range(m.njnt))
    assert names == ares.DOF_NAMES  # model order is the shared order
    assert list(robot.qpos_index) == list(range(132))
    assert tuple(m.actuator(i).name for i in range(m.nu)) == ares.DOF_NAMES
    count = lambda pred: sum(1 for n in names if pred(n))  # noqa: E731
    assert count(lambda n: n.startswith("spine_")) == 72
    for side in "lr":
        assert count(lambda n: n.split("_")[0] == side and n.split("_")[1] in ares.ARM) == 15
        assert count(lambda n: n.split("_")[0] == side and n.split("_")[1] in ares.LEG) == 12
    assert count(lambda n: n.startswith("neck_")) == 3 and count(lambda n: n.startswith("head_")) == 3
    # three hinges per joint body, about x, y, z in that order, anchored at the body origin
    for j, joint in enumerate(ares.JOINTS):
        ids = [m.joint(f"{joint}_{a}").id for a in ares.AXES]
        assert len({m.jnt_bodyid[i] for i in ids}) == 1 and m.body(m.jnt_bodyid[ids[0]]).name == joint
        assert np.allclose([m.jnt_axis[i] for i in ids], np.eye(3))
        assert np.allclose([m.jnt_pos[i] for i in ids], 0.0)


def test_adult_male_size_and_mass(robot: Robot):
    m, d = robot.model, robot.data
    assert 74.0 <= m.body_subtreemass[0] <= 76.0
    d.qpos[:] = 0.0
    mujoco.mj_forward(m, d)
    # crown of the head (ellipsoid) and soles (toe boxes) at the zero pose
    assert 1.78 <= d.geom("head").xpos[2] + m.geom_size[m.geom("head").id][2] <= 1.82
    assert -0.01 <= d.geom("l_toes").xpos[2] - m.geom_size[m.geom("l_toes").id][2] <= 0.01
    assert np.isclose(d.body("pelvis").xpos[2], 1.0)


def test_zero_pose_is_the_t_pose_facing_plus_x(robot: Robot):
    q = robot.zero()
    _, rots = robot.body_frames(q)
    assert np.allclose(rots, np.eye(3))  # every body frame world-aligned
    lf, rf = robot.site_position("l_fist", q), robot.site_position("r_fist", q)
    ls = robot.body_positions(q)["l_shoulder"]
    assert lf[1] > 0.75 and rf[1] < -0.75  # arms straight out, left = +y
    assert np.isclose(lf[2], ls[2]) and np.isclose(lf[0], 0.0)  # horizontal, in the frontal plane
    toes = robot.body_positions(q)["l_toes"]
    assert toes[0] > 0.1  # feet point forward, +x
    assert np.allclose(lf * [1, -1, 1], rf)  # left/right mirror images
    assert robot.site_position("head", q)[2] > robot.site_position("chest", q)[2] > 1.0


def test_hinges_compose_as_rx_ry_rz(robot: Robot):
    rng = np.random.default_rng(3)
    for joint in ("r_shoulder", "spine_07", "l_hip", "head"):
        idx = robot.dof_indices(f"{joint}_{a}" for a in ares.AXES)
        lo, hi = robot.limits[idx].T
        q = robot.zero()
        q[idx] = rng.uniform(lo, hi)
        _, rots = robot.body_frames(q)
        body = robot.model.body(joint)
        relative = rots[body.parentid[0]].T @ rots[body.id]
        assert np.allclose(relative, rotation_xyz(*q[idx]), atol=1e-12)
        assert not np.allclose(relative, rotation_xyz(*q[idx][::-1]), atol=1e-3)  # order matters


def test_site_jacobian_matches_finite_differences(robot: Robot):
    rng = np.random.default_rng(7)
    lo, hi = robot.limits.T
    q = rng.uniform(lo, hi) * 0.5
    for site in ("r_fist", "l_elbow", "head"):
        jac = robot.site_jacobian(site, q)
        assert jac.shape == (3, 132)
        eps = 1e-6
        numeric = np.empty((3, 132))
        for i in range(132):
            dq = np.zeros(132)
            dq[i] = eps
            numeric[:, i] = (robot.site_position(site, q + dq) - robot.site_position(site, q - dq)) / (2 * eps)
        assert np.allclose(jac, numeric, atol=1e-6)
    # the fist does not move with the legs
    assert np.allclose(robot.site_jacobian("r_fist", q)[:, robot.dof_indices(["l_hip_y", "r_knee_y"])], 0.0)


def test_limits_are_human_and_the_spine_shares_one_range(robot: Robot):
    lims = robot.limits
    assert lims.shape == (132, 2) and np.all(lims[:, 0] < lims[:, 1])
    assert np.all(lims[:, 0] <= 0) and np.all(lims[:, 1] >= 0)  # the zero pose is reachable
    assert np.all(np.abs(lims) <= np.radians(151))
    spine_y = lims[robot.dof_indices(f"{s}_y" for s in ares.SPINE)]
    assert np.isclose(spine_y.sum(axis=0), np.radians([-30, 80])).all()  # whole-spine flexion range
    knee = lims[robot.dof_index("l_knee_y")]
    assert knee[1] > np.radians(140) and knee[0] > -np.radians(10)
    assert np.allclose(lims[robot.dof_index("l_elbow_z")], -lims[robot.dof_index("r_elbow_z")][::-1])


def test_every_named_site_exists(robot: Robot):
    for site in SITES:
        assert robot.site_position(site, robot.zero()).shape == (3,)
    with pytest.raises(KeyError, match="unknown site"):
        robot.site_position("l_foot", robot.zero())
    with pytest.raises(KeyError, match="unknown DOF"):
        robot.dof_index("l_shoulder_w")
    with pytest.raises(ValueError, match="shape"):
        robot.site_position("head", np.zeros(131))
    assert unknown_dofs(["r_elbow_z", "nose_x"]) == ["nose_x"]


def test_collisions_where_they_matter(robot: Robot):
    m, d = robot.model, robot.data
    q = robot.zero()
    q[robot.dof_index("l_shoulder_x")], q[robot.dof_index("r_shoulder_x")] = -np.pi / 2, np.pi / 2
    for pose, expect in ((robot.zero(), False), (q, False)):  # T-pose and arms down: no contact
        d.qpos[:] = pose
        mujoco.mj_forward(m, d)
        assert (d.ncon > 0) == expect
    q = robot.zero()  # right arm swung across the chest: the hand hits the torso
    q[robot.dof_index("r_shoulder_z")], q[robot.dof_index("r_elbow_z")] = 1.3, 2.5
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    pairs = {frozenset((m.geom(c.geom1).name, m.geom(c.geom2).name)) for c in d.contact[: d.ncon]}
    assert any("r_wrist" in p or "r_fingers" in p for p in pairs)


def test_servo_step_response_settles():
    """Step a few joints from the zero pose: every DOF within 0.01 rad of its target by 1.0 s."""
    robot = Robot.load()
    m, d = robot.model, mujoco.MjData(robot.model)
    targets = {"r_shoulder_x": -1.2, "r_elbow_z": 1.5, "l_shoulder_z": -0.8, "neck_z": 0.4,
               "l_hip_y": -0.8, "r_fingers_x": 0.9, "spine_10_y": 0.02}
    for name, value in targets.items():
        d.ctrl[robot.dof_index(name)] = value
    worst_at = {}
    while d.time < 1.0 - 1e-9:
        mujoco.mj_step(m, d)
        worst_at[round(d.time, 3)] = np.abs(d.qpos - d.ctrl).max()
    assert worst_at[0.1] > 0.05  # it really moved from far away
    assert max(v for t, v in worst_at.items() if t >= 1.0 - 1e-9) < 0.01
    assert np.abs(d.qvel).max() < 0.1


def test_free_floating_option():
    robot = Robot.load(free_floating=True)
    assert robot.model.nq == 139 and robot.model.nv == 138
    assert robot.qpos_index[0] == 7 and robot.qvel_index[0] == 6
    fixed = Robot.load()
    q = np.random.default_rng(1).uniform(*fixed.limits.T) * 0.3
    assert np.allclose(robot.site_position("r_fist", q), fixed.site_position("r_fist", q))
    assert np.allclose(robot.site_jacobian("r_fist", q), fixed.site_jacobian("r_fist", q))
