"""The boom in MuJoCo: rate commands into the valve servos, physics at 500 Hz with gravity."""

from __future__ import annotations

import mujoco
import numpy as np

from boomd.model import BoomModel
from boomd.task import CONTROL_HZ
from sim_bridge.mjcf import MM, joint_scale, load_mujoco


class MujocoBoom:
    """Same interface as boomd.task.KinematicBoom: reset(q) and step(rates) → q (rad, mm)."""

    def __init__(self, model: BoomModel, physics_hz: float = 500.0, control_hz: float = CONTROL_HZ,
                 gravity: bool = True):
        self.model = model
        self.mj = load_mujoco(model, physics_hz=physics_hz, gravity=gravity)
        self.data = mujoco.MjData(self.mj)
        self.scale = joint_scale(model)
        self.substeps = int(round(physics_hz / control_hz))
        self.site = self.mj.site("drill_end").id

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[: self.model.n_joints] / self.scale

    @property
    def q_dot(self) -> np.ndarray:
        return self.data.qvel[: self.model.n_joints] / self.scale

    def reset(self, q) -> np.ndarray:
        mujoco.mj_resetData(self.mj, self.data)
        self.data.qpos[: self.model.n_joints] = self.model.clip(np.asarray(q, float)) * self.scale
        self.data.act[:] = self.data.qpos[: self.model.n_joints]  # the servos hold the start posture
        mujoco.mj_forward(self.mj, self.data)
        return self.q.copy()

    def step(self, rates, substeps: int | None = None) -> np.ndarray:
        self.data.ctrl[:] = np.asarray(rates, float) * self.scale
        mujoco.mj_step(self.mj, self.data, nstep=substeps or self.substeps)
        return self.q.copy()

    def set_posture(self, q) -> None:
        """Place the boom at q without dynamics (for kinematic checks)."""
        self.data.qpos[: self.model.n_joints] = np.asarray(q, float) * self.scale
        mujoco.mj_kinematics(self.mj, self.data)

    def drill_end_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Bit tip (mm) and drilling direction of the drill-end site."""
        tip = self.data.site_xpos[self.site] / MM
        direction = self.data.site_xmat[self.site].reshape(3, 3)[:, 2].copy()
        return tip, direction
