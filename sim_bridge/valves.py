"""Each joint node's hardware: a proportional valve driver and an absolute encoder.

The valve turns a rate set-point (rad/s or mm/s) into the cylinder's rate the way a real
hydraulic valve does, so that a controller proven on the kinematic model meets the things it
will meet on the machine: dead time, a residual deadband, a gain error, saturation and a lag.
The encoder samples the joint at its period, quantised to the SPEC §6 resolution, with noise.
Both work on all eight joints at once (numpy arrays, one entry per joint).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from sim_bridge.config import EncoderConfig, ValveConfig


class ValveBank:
    """Set-point → flow for eight joints, advanced in physics steps of `dt` seconds.

    Order along the signal path: dead time (the set-point takes effect `dead_time_s` after it
    arrived), residual deadband (|u| below it gives no flow; above it the driver's overlap
    compensation passes u unchanged), gain error (fixed per joint, seeded), saturation at
    a_max, then a first-order lag on the flow.
    """

    def __init__(self, a_max, config: ValveConfig, dt: float, rng: np.random.Generator):
        self.a_max = np.asarray(a_max, float)
        self.config = config
        self.dt = dt
        self.deadband = config.deadband_fraction * self.a_max
        self.limit = config.saturation_fraction * self.a_max
        self.gain = 1.0 + rng.uniform(-config.gain_error, config.gain_error, self.a_max.shape)
        self.alpha = 1.0 - math.exp(-dt / config.lag_s) if config.lag_s > 0 else 1.0
        self.setpoint = np.zeros_like(self.a_max)  # what the spool currently sees (after dead time)
        self.flow = np.zeros_like(self.a_max)
        self._target = np.zeros_like(self.a_max)
        self.manual: np.ndarray | None = None
        self._pending: deque[tuple[float, int, float]] = deque()

    def command(self, joint: int, rate: float, t: float) -> None:
        """A set-point for one joint that arrived at simulated time t."""
        self._pending.append((t + self.config.dead_time_s, joint, float(rate)))

    def command_all(self, rates, t: float) -> None:
        for j, rate in enumerate(np.asarray(rates, float)):
            self.command(j, rate, t)

    def hold(self, joint: int) -> None:
        """Stop at once (a node's own stop, e.g. comm-lost): no dead time, the spool centres."""
        self._pending = deque(p for p in self._pending if p[1] != joint)
        self.setpoint[joint] = 0.0
        self._target = self.target_flow()

    def set_manual(self, rates) -> None:
        """Manual mode (the operator's levers) overrides the CAN set-points; None ends it."""
        self.manual = None if rates is None else np.asarray(rates, float)
        self._target = self.target_flow()

    def target_flow(self) -> np.ndarray:
        u = self.setpoint if self.manual is None else self.manual
        u = np.where(np.abs(u) < self.deadband, 0.0, u) * self.gain
        return np.clip(u, -self.limit, self.limit)

    def step(self, t: float) -> np.ndarray:
        """Advance one physics step ending at t; returns the flow (joint rate) for that step."""
        pending = self._pending
        if pending and pending[0][0] <= t + 1e-12:
            while pending and pending[0][0] <= t + 1e-12:
                _, joint, rate = pending.popleft()
                self.setpoint[joint] = rate
            self._target = self.target_flow()  # only recomputed when a set-point changed
        self.flow += self.alpha * (self._target - self.flow)
        return self.flow

    def stop(self, joints) -> None:
        """Zero the flow of the given joints now (a mechanically stuck joint)."""
        self.flow[joints] = 0.0


class EncoderBank:
    """Absolute encoders: position quantised to one count, plus ±noise_counts of noise."""

    def __init__(self, prismatic, config: EncoderConfig, rng: np.random.Generator):
        self.config = config
        self.resolution = config.resolution(np.asarray(prismatic, bool))
        self.rng = rng

    def counts(self, q) -> np.ndarray:
        counts = np.rint(np.asarray(q, float) / self.resolution).astype(np.int64)
        n = self.config.noise_counts
        if n:
            counts = counts + self.rng.integers(-n, n + 1, counts.shape)
        return counts

    def sample(self, q) -> np.ndarray:
        """Measured position in joint units (rad, mm), a whole number of counts."""
        return self.counts(q) * self.resolution
