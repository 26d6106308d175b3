"""The robot's punch, derived from the human-fitted one: reproducible, starts at the guard, stays
within Ares's limits, ends where the human's fist ended."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from shared import ares
from shared.control.posture import Posture
from shared.mocap.performable import derive_performable
from shared.primitive import PRIMITIVES_DIR, Primitive
from shared.robot import Robot

HUMAN = PRIMITIVES_DIR / "segments" / "punch.primitive.json"


@pytest.fixture(scope="module")
def derived():
    lines: list[str] = []
    robot = Robot.load()
    punch, report = derive_performable(Primitive.load(HUMAN), Posture.load(PRIMITIVES_DIR / "guard.json"), robot,
                                       log=lines.append)
    return punch, report, lines, robot


@pytest.mark.regenerates
def test_committed_punch_is_what_the_derivation_makes(derived, capsys):
    """models/primitives/derive.py's output: the same movements (Primitive.differences: dense
    trajectories within 1e-6 rad, adverbs and metadata exactly; a stale file means: rerun the
    script after refitting the human punch); ``--check`` says so, and fails on a changed file."""
    punch, _, lines, _ = derived
    committed = Primitive.load(PRIMITIVES_DIR / "punch.json")
    assert punch.differences(committed) == [] and len(lines) == len(punch.exemplars)
    sys.path.insert(0, str(PRIMITIVES_DIR))
    try:
        import derive
    finally:
        sys.path.remove(str(PRIMITIVES_DIR))
    assert derive.DERIVED == {"punch.json": "segments/punch.primitive.json"}
    assert derive.main(["--check"]) == 0 and "punch.json: up to date" in capsys.readouterr().out
    moved = punch.model_copy(update={"exemplars": [punch.exemplars[0].model_copy(update={"duration_s": 0.3}),
                                                   *punch.exemplars[1:]]})
    assert any("duration" in d for d in derive.differences("punch.json", moved.to_json(), PRIMITIVES_DIR / "punch.json"))


def test_derived_punch_is_performable_from_the_guard_within_limits(derived):
    punch, report, _, robot = derived
    human = Primitive.load(HUMAN)
    guard = Posture.load(PRIMITIVES_DIR / "guard.json")
    q_guard = guard.vector(ares.DOF_NAMES)
    index = robot.dof_indices(punch.dofs)
    assert punch.name == "punch" and punch.effector == "r_fist" and punch.precondition.posture == "guard"
    assert set(human.dofs) < set(punch.dofs) and {"spine_01_z", "spine_24_z"} <= set(punch.dofs)
    lo, hi = robot.limits[index, 0], robot.limits[index, 1]
    t = np.linspace(0, 1, 501)
    for i, ex in enumerate(punch.exemplars):
        q = punch.exemplar_trajectory(i, t)
        assert np.abs(q[0] - q_guard[index]).max() < 5e-3  # starts at the guard (measured ≤ 0.16°: fit ripple)
        assert (q >= lo - 5e-3).all() and (q <= hi + 5e-3).all()  # within the limits (≤ 0.3° of fit ripple)
        assert ex.duration_s == human.exemplars[i].duration_s
        end = q_guard.copy()
        end[index] = q[-1]
        np.testing.assert_allclose(robot.site_position("r_fist", end), ex.adverbs, atol=1e-5)
    # measured: 0.13–0.90 cm from the human's end positions; fit MSE ≤ 6.7e-7 rad²; 2.0 cm from the body
    assert max(report.end_error_m) < 0.012 and max(report.fit_mse_rad2) < 1e-6
    assert min(report.min_clearance_m) > 0.015


def test_derivation_needs_effector_targets(derived):
    human = Primitive.load(HUMAN)
    other = human.model_copy(update={"effector": None})
    with pytest.raises(ValueError, match="effector"):
        derive_performable(other, Posture.load(PRIMITIVES_DIR / "guard.json"), derived[3], log=lambda _: None)
