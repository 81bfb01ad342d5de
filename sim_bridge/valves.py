"""Each joint node's hardware: a proportional valve driver and an absolute encoder.

The valve turns a rate set-point (rad/s or mm/s) into the cylinder's rate the way a real
hydraulic valve does, so that a controller proven on the kinematic model meets the things it
will meet on the machine: dead time, a residual deadband, a gain error, saturation and a lag.
The encoder samples the joint at its period, quantised to the SPEC §6 resolution, with noise.
Both work on all eight joints at once (numpy arrays, one entry per joint).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from boomd import actuator
from boomd.actuator import EncoderParams, ValveParams


class ValveBank:
    """Set-point → flow for eight joints, advanced in physics steps of `dt` seconds, through the
    one actuator model (`boomd.actuator`): a set-point takes effect `dead_time_s` after it arrived;
    each physics step integrates the lag exactly toward `boomd.actuator.target_flow`. Each joint's
    gain and deadband are drawn once per run (seeded).
    """

    def __init__(self, a_max, config: ValveParams, dt: float, rng: np.random.Generator):
        self.a_max = np.asarray(a_max, float)
        self.config = config
        self.dt = dt
        self.draw = actuator.draw_valves(config, self.a_max, rng)
        self.gain, self.deadband = self.draw.gain, self.draw.deadband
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
        return actuator.target_flow(self.setpoint if self.manual is None else self.manual, self.draw)

    def step(self, t: float) -> np.ndarray:
        """Advance one physics step ending at t; returns the flow (joint rate) at its end. A set-point
        due at or before the step's start drives the whole step (the dead time is exact)."""
        pending = self._pending
        start = t - self.dt + 1e-9
        if pending and pending[0][0] <= start:
            while pending and pending[0][0] <= start:
                _, joint, rate = pending.popleft()
                self.setpoint[joint] = rate
            self._target = self.target_flow()  # only recomputed when a set-point changed
        _, self.flow = actuator.lag(self.flow, self._target, self.dt, self.config.lag_s)
        return self.flow

    def stop(self, joints) -> None:
        """Zero the flow of the given joints now (a mechanically stuck joint)."""
        self.flow[joints] = 0.0


class EncoderBank:
    """Absolute encoders: position quantised to one count, plus ±noise_counts of noise."""

    def __init__(self, prismatic, config: EncoderParams, rng: np.random.Generator):
        self.config = config
        self.resolution = config.resolution(prismatic)
        self.rng = rng

    def counts(self, q) -> np.ndarray:
        return actuator.encoder_counts(q, self.resolution, self.config.noise_counts, self.rng)

    def sample(self, q) -> np.ndarray:
        """Measured position in joint units (rad, mm), a whole number of counts."""
        return self.counts(q) * self.resolution
