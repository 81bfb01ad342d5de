"""The physical boom the nodes sit on: MuJoCo (physics ≥ 500 Hz, gravity, end stops) driven
by the valve bank and read by the encoders. No CAN here; the nodes (sim_bridge.nodes) talk to
the bus and tell the plant what their valves were commanded.
"""

from __future__ import annotations

import mujoco
import numpy as np

from boomd.model import BoomModel
from sim_bridge.config import BridgeConfig
from sim_bridge.mujoco_boom import MujocoBoom
from sim_bridge.valves import EncoderBank, ValveBank


class Plant:
    def __init__(self, model: BoomModel, config: BridgeConfig):
        self.model = model
        self.config = config
        rng = np.random.default_rng(config.seed)
        self.boom = MujocoBoom(model, physics_hz=config.physics_hz, gravity=config.gravity)
        self.dt = 1.0 / config.physics_hz
        self.valves = ValveBank(model.a_max, config.valve, self.dt, rng)
        self.encoders = EncoderBank(model.prismatic, config.encoder, rng)
        self.steps_per_sample = int(round(config.encoder.period_s / self.dt))
        self.stuck = np.zeros(model.n_joints, bool)
        self.n = 0
        self.reset(config.start_q if config.start_q is not None else model.home)

    @property
    def t(self) -> float:
        """Simulated seconds since the start (a whole number of physics steps)."""
        return self.n * self.dt

    @property
    def q(self) -> np.ndarray:
        return self.boom.q

    @property
    def q_dot(self) -> np.ndarray:
        return self.boom.q_dot

    def reset(self, q, settle_s: float = 0.5) -> np.ndarray:
        """Place the boom at q and let it settle under gravity (the servos take up the load)
        before simulated time starts, so the first feedback frame shows a boom at rest."""
        self.boom.reset(self.model.check_posture(q, "start_q"))
        self.boom.step(np.zeros(self.model.n_joints), substeps=int(round(settle_s / self.dt)))
        self.boom.data.qvel[:] = 0.0
        return self.boom.q.copy()

    def step(self, n: int = 1) -> None:
        """Advance n physics steps: valves (dead time, deadband, gain, saturation, lag) → MuJoCo."""
        ctrl, scale = self.boom.data.ctrl, self.boom.scale
        mj, data = self.boom.mj, self.boom.data
        stuck = self.stuck if self.stuck.any() else None
        for _ in range(n):
            self.n += 1
            flow = self.valves.step(self.n * self.dt)
            if stuck is not None:
                self.valves.stop(stuck)
                flow = np.where(stuck, 0.0, flow)
            np.multiply(flow, scale, out=ctrl)  # MuJoCo units: rad/s and m/s
            mujoco.mj_step(mj, data)

    def sample(self) -> np.ndarray:
        """Encoder reading of all joints now (quantised, with noise), in rad and mm."""
        return self.encoders.sample(self.boom.q)
