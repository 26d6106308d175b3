"""Model-based feedforward for position servos: the command that makes them track a plan.

A MuJoCo position servo applies ``kp (u − q) − kv q̇``. To follow a planned (q, q̇, q̈) the
joints need the inverse-dynamics forces τ = M(q) q̈ + c(q, q̇) − passive (gravity compensation
included), so the servo target must be ``u = q + (τ + kv q̇) / kp``. Without it the arm lags its
plan and — more importantly on Ares — the 24-joint spine, whose targets stay constant, is
deflected by the arm's reaction forces (centimetres at the fist). Still open loop: only the plan
goes in, never the measured state. Constraints (contacts, limits) are left out of the model.

Usage::

    ff = InverseDynamicsFeedforward(Robot.load())
    u = ff(q, qd, qdd)      # all (132,), radians
"""

from __future__ import annotations

import mujoco
import numpy as np


class InverseDynamicsFeedforward:
    def __init__(self, robot) -> None:
        model = robot.model
        self.model = mujoco.MjModel.from_xml_string("<mujoco/>") if model is None else _copy(model)
        self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        self.data = mujoco.MjData(self.model)
        self.qpos_index = np.asarray(robot.qpos_index)
        self.qvel_index = np.asarray(robot.qvel_index)
        ids = np.array([self.model.actuator(n).id for n in robot.dof_names])
        self.kp = self.model.actuator_gainprm[ids, 0].copy()
        self.kv = -self.model.actuator_biasprm[ids, 2].copy()
        if np.any(self.kp <= 0) or np.any(self.kv < 0):
            raise ValueError("the model's actuators are not position servos with kp > 0, kv ≥ 0")

    def torques(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        d = self.data
        d.qpos[self.qpos_index] = q
        d.qvel[:] = 0.0
        d.qacc[:] = 0.0
        d.qvel[self.qvel_index] = qd
        d.qacc[self.qvel_index] = qdd
        mujoco.mj_inverse(self.model, d)
        return d.qfrc_inverse[self.qvel_index].copy()

    def __call__(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return q + (self.torques(q, qd, qdd) + self.kv * qd) / self.kp


def _copy(model: mujoco.MjModel) -> mujoco.MjModel:
    import copy

    return copy.deepcopy(model)
