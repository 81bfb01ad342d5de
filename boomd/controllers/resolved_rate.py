"""Resolved-rate control: joint rates from the damped pseudo-inverse of the task Jacobian.

An integrated controller with no full IK: each cycle it asks for the joint rates that move the
bit tip toward the collar and the preview point toward the toe, weighted by each joint's a_max
so radians and millimetres are comparable, and scales the whole vector down to respect a_max
(keeping its direction).

The boom has 8 joints for a 5-D task, so the rates have a 3-D null space; it is used to keep
the joints away from their limits: a joint in the outer part of its range is pushed back toward
the middle by a rate projected into the null space of the task (so, to first order, the tip and
the preview point don't feel it), and only with the speed the task leaves unused, so the
alignment is never slowed down for it. The push fades out over the last `limit_fade_mm` of the
approach, so a posture that must sit near a limit is held still, not leaked out of alignment.
"""

from __future__ import annotations

import numpy as np

from boomd.controllers.base import Controller, register
from boomd.ik import error_and_jacobian
from boomd.task import CONTROL_HZ


@register("resolved-rate")
class ResolvedRate(Controller):
    name = "resolved-rate"

    def __init__(self, model, gain_per_s: float = 3.0, damping: float = 0.05, control_hz: float = CONTROL_HZ,
                 limit_gain: float = 1.0, limit_zone: float = 0.6, limit_fade_mm: float = 20.0):
        super().__init__(model)
        self.gain = gain_per_s
        self.damping = damping
        self.dt = 1.0 / control_hz
        self.limit_gain = limit_gain  # null-space rate (fraction of a_max) at a joint limit; 0 turns it off
        self.limit_zone = limit_zone  # the push starts this far out from the middle (fraction of half-range)
        self.limit_fade_mm = limit_fade_mm
        self._mid = 0.5 * (model.q_max + model.q_min)
        self._half = 0.5 * (model.q_max - model.q_min)

    def limit_push(self, q):
        """Wanted rates (fractions of a_max) away from the limits: zero in the middle of each range,
        growing linearly to limit_gain at a limit."""
        rho = (np.asarray(q, float) - self._mid) / self._half
        excess = np.clip((np.abs(rho) - self.limit_zone) / (1.0 - self.limit_zone), 0.0, 1.0)
        return -self.limit_gain * np.sign(rho) * excess

    def describe(self):
        return {"name": self.name, "gain_per_s": self.gain, "damping": self.damping, "limit_gain": self.limit_gain}

    def task_fraction(self, q, collar_mm, toe_mm, length_mm, frames_of_q=None):
        """The task's rates as fractions of a_max for postures q (K, 8), one hole or one per row, before
        the null-space push: (fraction (K, 8), weighted Jacobian (K, 6, 8), blocked (K, 8), error (K, 6)).
        Batched so that a trainer can ask it for a whole set of rollouts at once (learn.bptt --expert)."""
        q = np.asarray(q, dtype=float)
        # (collar − tip, toe − preview point) and their 6×8 Jacobian from one FK pass (the caller's)
        error, jac = error_and_jacobian(self.model, q, collar_mm, toe_mm, length_mm, frames_of_q=frames_of_q)
        # Weight columns by a_max: solve for rates as fractions of each joint's top speed.
        weighted = jac * self.model.a_max
        # Never ask for more than one cycle's worth of motion toward the target.
        wanted = error * min(self.gain, 1.0 / self.dt)
        jjt = weighted @ weighted.swapaxes(-1, -2)
        damping = (self.damping * np.sqrt(np.trace(jjt, axis1=-2, axis2=-1) / 6.0)) ** 2
        regularised = jjt + damping[:, None, None] * np.eye(6)
        fraction = (weighted.swapaxes(-1, -2) @ np.linalg.solve(regularised, wanted[..., None]))[..., 0]
        # A joint at a limit can't move further out: drop that component and resolve again.
        blocked = ((q <= self.model.q_min) & (fraction < 0)) | ((q >= self.model.q_max) & (fraction > 0))
        rows = np.flatnonzero(blocked.any(-1))
        if rows.size:
            weighted[rows] = np.where(blocked[rows, None, :], 0.0, weighted[rows])
            w = weighted[rows]
            again = w @ w.swapaxes(-1, -2) + damping[rows, None, None] * np.eye(6)
            fraction[rows] = (w.swapaxes(-1, -2) @ np.linalg.solve(again, wanted[rows, :, None]))[..., 0]
        peak = np.max(np.abs(fraction), axis=-1, keepdims=True)
        fraction = np.where(peak > 1.0, fraction / np.maximum(peak, 1e-300), fraction)
        return fraction, weighted, blocked, error

    def command(self, q, hole, pose=None, previous=None):
        q = np.asarray(q, dtype=float)
        fraction, weighted, blocked, error = (a[0] for a in self.task_fraction(
            q[None], hole.collar_mm, hole.toe_mm, hole.length_mm, frames_of_q=None if pose is None else pose.frames[None]))
        if self.limit_gain > 0.0:
            fade = min(1.0, float(np.linalg.norm(error)) / self.limit_fade_mm)
            fraction = fraction + self._null_motion(weighted, q, fraction, blocked, fade)
        return fraction * self.model.a_max

    def _null_motion(self, weighted, q, fraction, blocked, fade):
        """The limit push projected into the task's null space, scaled to the speed left over."""
        push = self.limit_push(q) * fade
        push[blocked] = 0.0
        if not push.any():
            return push
        fixed = blocked.copy()
        for _ in range(3):
            # An exact projector (not the damped one above, which would leak the push into the task);
            # a fixed joint has its column dropped, so the null motion leaves it alone.
            cols = np.where(fixed, 0.0, weighted)
            _, sv, vt = np.linalg.svd(cols)
            rows = vt[: int(np.sum(sv > 1e-4 * sv[0]))]
            null = np.where(fixed, 0.0, push)
            null = null - rows.T @ (rows @ null)
            # A joint at a limit must not be driven out of range by it (the clip would bend the motion
            # out of the null space): fix it and project again.
            out = ~fixed & (((q <= self.model.q_min) & (fraction + null < 0)) | ((q >= self.model.q_max) & (fraction + null > 0)))
            if not out.any():
                break
            fixed |= out
        else:
            return np.zeros_like(push)
        # Largest share s ≤ 1 of it that keeps every joint within ±a_max on top of the task's rates.
        room = np.where(null > 0, 1.0 - fraction, -1.0 - fraction)
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(np.abs(null) > 1e-12, room / null, np.inf)
        return null * float(np.clip(np.min(share), 0.0, 1.0))
