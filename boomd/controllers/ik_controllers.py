"""Planning baselines: solve the IK once per hole, then drive the joints to that posture.

`ik-sequential` is the paper's hierarchical method (joint 1, 2, …, 8 in turn, each at its
a_max), `ik-synchronized` moves all joints at once, scaled so they arrive together. Both take
the IK posture nearest the start (boomd.ik) and command exactly what lands on it: a joint's
last step is the remainder, so a move of Δ takes ceil(|Δ| / (a_max/f)) steps.

If the IK finds no reaching posture the controller holds still and says why in `failure`
(and in `describe()`): it never wanders toward a best guess.
"""

from __future__ import annotations

import math

import numpy as np

from boomd import ik
from boomd.controllers.base import Controller, register
from boomd.task import CONTROL_HZ

ARRIVED = 1e-9  # a joint this close (rad | mm) to its target counts as there


class _IKPlanned(Controller):
    def __init__(self, model, control_hz: float = CONTROL_HZ):
        super().__init__(model)
        self.dt = 1.0 / control_hz
        self.step = ik.step_size(model, control_hz)
        self.target: np.ndarray | None = None
        self.solution: ik.IKResult | None = None
        self.failure: str | None = None
        self._hole_id: str | None = None

    def reset(self, q, hole):
        self.solution = ik.solve_hole(self.model, hole, q)
        self.failure = None if self.solution.reached else f"hole {hole.id}: {self.solution.message}"
        self.target = self.solution.q.copy() if self.solution.reached else None
        self._hole_id = hole.id

    def _ensure(self, q, hole):
        if self._hole_id != hole.id:
            self.reset(q, hole)  # command() without reset() for this hole: plan now

    def single_move_steps(self, q_start) -> np.ndarray:
        """Steps each joint needs alone at a_max to reach the planned posture from q_start."""
        return np.ceil(np.abs(self.target - q_start) / self.step - 1e-9).astype(int)

    def describe(self):
        out = {"name": self.name}
        if self.failure:
            out["failure"] = self.failure
        return out


@register("ik-sequential")
class IKSequential(_IKPlanned):
    """The paper's hierarchical baseline: one joint at a time, in order 1…8, each at full speed."""

    name = "ik-sequential"

    def command(self, q, hole, pose=None, previous=None):
        self._ensure(q, hole)
        rates = np.zeros(self.model.n_joints)
        if self.target is None:
            return rates
        q = np.asarray(q, float)
        for j in range(self.model.n_joints):
            gap = self.target[j] - q[j]
            if abs(gap) > ARRIVED:
                rates[j] = np.clip(gap / self.dt, -self.model.a_max[j], self.model.a_max[j])
                break
        return rates


@register("ik-synchronized")
class IKSynchronized(_IKPlanned):
    """All joints start together and arrive together: each at the rate that takes the slowest's time."""

    name = "ik-synchronized"

    def command(self, q, hole, pose=None, previous=None):
        self._ensure(q, hole)
        if self.target is None:
            return np.zeros(self.model.n_joints)
        gap = self.target - np.asarray(q, float)
        remaining = math.ceil(float(np.max(np.abs(gap) / self.step)) - 1e-9)
        if remaining <= 0:
            return np.zeros(self.model.n_joints)
        return np.clip(gap / (remaining * self.dt), -self.model.a_max, self.model.a_max)
