"""Resolved-rate control: joint rates from the damped pseudo-inverse of the task Jacobian.

An integrated controller with no full IK: each cycle it asks for the joint rates that move the
bit tip toward the collar and the preview point toward the toe, weighted by each joint's a_max
so radians and millimetres are comparable, and scales the whole vector down to respect a_max
(keeping its direction).
"""

from __future__ import annotations

import numpy as np

from boomd.controllers.base import Controller, register
from boomd.kinematics import forward, jacobian
from boomd.task import CONTROL_HZ


@register("resolved-rate")
class ResolvedRate(Controller):
    name = "resolved-rate"

    def __init__(self, model, gain_per_s: float = 3.0, damping: float = 0.05, control_hz: float = CONTROL_HZ):
        super().__init__(model)
        self.gain = gain_per_s
        self.damping = damping
        self.dt = 1.0 / control_hz

    def command(self, q, hole):
        q = np.asarray(q, dtype=float)
        pose = forward(self.model, q)
        error = np.concatenate([hole.collar_mm - pose.tip_mm, hole.toe_mm - pose.preview_point_mm(hole.length_mm)])
        # Weight columns by a_max: solve for rates as fractions of each joint's top speed.
        weighted = jacobian(self.model, q, hole.length_mm) * self.model.a_max
        # Never ask for more than one cycle's worth of motion toward the target.
        wanted = error * min(self.gain, 1.0 / self.dt)
        jjt = weighted @ weighted.T
        damping = (self.damping * np.sqrt(np.trace(jjt) / 6.0)) ** 2
        fraction = weighted.T @ np.linalg.solve(jjt + damping * np.eye(6), wanted)
        # A joint at a limit can't move further out: drop that component and resolve again.
        blocked = ((q <= self.model.q_min) & (fraction < 0)) | ((q >= self.model.q_max) & (fraction > 0))
        if blocked.any():
            weighted[:, blocked] = 0.0
            jjt = weighted @ weighted.T
            fraction = weighted.T @ np.linalg.solve(jjt + damping * np.eye(6), wanted)
        peak = np.max(np.abs(fraction))
        if peak > 1.0:
            fraction = fraction / peak
        return fraction * self.model.a_max
