"""The joint node's actuator: one definition of its valve driver and its encoder.

A hydraulic joint does not do what it is told at once: the rate set-point reaches the spool
after a dead time, a residual deadband swallows small set-points, each joint's flow gain is off
by a few per cent, the flow saturates and it follows the set-point through a first-order lag.
Its encoder reports whole counts with a count of noise. A controller trained or proven against
one copy of this and run against another is how sim-to-real gaps are made, so the sim bridge
(at every physics step), the numpy training env and the differentiable trainer (at every control
step) all call the functions here, written once for numpy and torch (`xp`), and the daemon's
braking and compensation assumptions are checked against the same parameters.

Discretisation: the lag is integrated exactly over any interval in which the target flow is
constant (`lag`). Chaining physics steps therefore gives the same flow as one control step split
at the dead time (`control_step`), to rounding.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ValveParams:
    """The valve driver of every joint node, as the bridge YAML's `valve:` section states it."""

    deadband_fraction: float = 0.02  # residual deadband, fraction of a_max: |set-point| below it → no flow
    deadband_spread: float = 0.25  # each joint's deadband is drawn once in deadband · (1 ± this)
    lag_s: float = 0.15  # first-order lag of spool and cylinder
    gain_error: float = 0.05  # each joint's flow gain is drawn once in 1 ± this
    dead_time_s: float = 0.02  # set-point arrival → spool starts to move
    saturation_fraction: float = 1.0  # flow saturates at this fraction of a_max


@dataclass(frozen=True)
class EncoderParams:
    """The absolute encoder of every joint node (the bridge YAML's `encoder:` section)."""

    period_s: float = 0.01  # one feedback frame per joint per period
    revolute_counts_per_turn: int = 2 ** 18
    linear_resolution_mm: float = 0.05
    noise_counts: int = 1  # uniform integer noise in ±this many counts

    @property
    def revolute_resolution_rad(self) -> float:
        return 2.0 * math.pi / self.revolute_counts_per_turn

    def resolution(self, prismatic) -> np.ndarray:
        """One count per joint, in the joint's units (rad or mm)."""
        return np.where(np.asarray(prismatic, bool), self.linear_resolution_mm, self.revolute_resolution_rad)


# Key → boomd.validate.typed spec: the one schema of both sections (the bridge YAML uses it).
VALVE_SCHEMA = {"deadband_fraction": ("number", 0.0, 0.5), "deadband_spread": ("number", 0.0, 0.9),
                "lag_s": ("number", 0.0, 5.0), "gain_error": ("number", 0.0, 0.5),
                "dead_time_s": ("number", 0.0, 1.0), "saturation_fraction": ("number", 0.1, 1.0)}
ENCODER_SCHEMA = {"period_s": ("number", 0.001, 0.1), "revolute_counts_per_turn": ("int", 360, 2 ** 30),
                  "linear_resolution_mm": ("number", 1e-4, 10.0), "noise_counts": ("int", 0, 1000)}


def fingerprint(valve: ValveParams, encoder: EncoderParams) -> str:
    """Short hash of the nominal actuator model a policy was trained against (recorded in it)."""
    text = json.dumps({"valve": asdict(valve), "encoder": asdict(encoder)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class ValveDraw:
    """One realisation of the valves: per-joint gain, deadband and saturation (joint units), lag and
    dead time; arrays broadcast over a batch (numpy or torch, shape (..., n_joints) or (..., 1))."""

    gain: object
    deadband: object
    limit: object
    lag_s: object
    dead_time_s: object


def draw_valves(params: ValveParams, a_max, rng: np.random.Generator, batch: tuple = ()) -> ValveDraw:
    """The nominal valves with each joint's gain and deadband drawn once (the bridge: per run)."""
    a_max = np.asarray(a_max, float)
    shape = batch + a_max.shape
    gain = 1.0 + rng.uniform(-params.gain_error, params.gain_error, shape)
    spread = rng.uniform(-params.deadband_spread, params.deadband_spread, shape)
    deadband = params.deadband_fraction * a_max * (1.0 + spread)
    return ValveDraw(gain=gain, deadband=deadband, limit=np.broadcast_to(params.saturation_fraction * a_max, shape).copy(),
                     lag_s=np.full(batch + (1,), params.lag_s), dead_time_s=np.full(batch + (1,), params.dead_time_s))


@dataclass(frozen=True)
class ValveRanges:
    """Domain randomisation for training: lag and dead time per episode, gain and deadband per joint."""

    lag_s: tuple = (0.10, 0.20)
    dead_time_s: tuple = (0.0, 0.04)
    deadband_fraction: tuple = (0.0, 0.03)
    gain_error: float = 0.05
    saturation_fraction: float = 1.0


def draw_randomized(ranges: ValveRanges, a_max, rng: np.random.Generator, k: int) -> ValveDraw:
    a_max = np.asarray(a_max, float)
    j = a_max.shape[0]
    return ValveDraw(gain=1.0 + rng.uniform(-ranges.gain_error, ranges.gain_error, (k, j)),
                     deadband=rng.uniform(*ranges.deadband_fraction, (k, j)) * a_max,
                     limit=np.broadcast_to(ranges.saturation_fraction * a_max, (k, j)).copy(),
                     lag_s=rng.uniform(*ranges.lag_s, (k, 1)), dead_time_s=rng.uniform(*ranges.dead_time_s, (k, 1)))


def target_flow(u, valves: ValveDraw, xp=np, straight_through: bool = False):
    """The flow the valve settles to for set-point u: nothing below the deadband, u · gain above it
    (the driver's own overlap compensation), saturated. `straight_through` (torch training only):
    the forward value is exact, the gradient passes as if there were no deadband."""
    passed = xp.where(xp.abs(u) < valves.deadband, xp.zeros_like(u), u)
    if straight_through:
        passed = u + (passed - u).detach()
    return xp.clip(passed * valves.gain, -valves.limit, valves.limit)


def lag(flow, target, duration_s, lag_s, xp=np):
    """Exact first-order lag over `duration_s` toward a constant target: (displacement, end flow)."""
    tau = lag_s + 1e-12  # lag 0: the flow follows at once
    decay = xp.exp(-duration_s / tau)
    return target * duration_s + (flow - target) * tau * (1.0 - decay), target + (flow - target) * decay


def control_step(u, u_prev, flow, valves: ValveDraw, dt: float, xp=np, straight_through: bool = False):
    """One control period of length dt after set-point u arrived (u_prev held before it): the
    previous set-point still drives the spool for the dead time, u for the rest. Returns the
    joint displacement over the period and the flow at its end. Needs dead time ≤ dt."""
    d1, v1 = lag(flow, target_flow(u_prev, valves, xp, straight_through), valves.dead_time_s, valves.lag_s, xp)
    d2, v2 = lag(v1, target_flow(u, valves, xp, straight_through), dt - valves.dead_time_s, valves.lag_s, xp)
    return d1 + d2, v2


def encoder_counts(q, resolution, noise_counts: int, rng: np.random.Generator | None):
    """Encoder reading in whole counts (numpy), ±noise_counts of uniform noise."""
    counts = np.rint(np.asarray(q, float) / resolution).astype(np.int64)
    if noise_counts and rng is not None:
        counts = counts + rng.integers(-noise_counts, noise_counts + 1, counts.shape)
    return counts
