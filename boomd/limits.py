"""The limit layer: the one place that decides which rates are sent (SPEC §7, like ros2_control's
joint_limits). Pure: the same inputs give the same output, no state is kept here.

Order per cycle, per joint:
1. any non-finite request → all zero and `fault` (the daemon goes to FAULT, enable off);
2. |u| ≤ rate_limit (a_max · rate_scale);
3. slew |u − u_prev| ≤ accel · dt;
4. position braking: the request is cut so that, if every later command ramps down to zero
   at the slew limit, the joint stops inside [q_min + margin, q_max − margin]. The stopping
   distance bound (for a first-order valve lag τ with dead time T_d, commands held one cycle
   dt) is

       gain · (τ·v⁺ + T_d·u_prev⁺ + dt·u + u²/(2·accel))

   because a first-order lag travels exactly τ·v₀ + ∫c dt beyond its input, and a slew-limited
   ramp from u travels at most u²/(2·accel). Past a limit only motion back into range remains.
   Where the joint is already unable to stop in time (a state the layer never leads into),
   braking wins over the slew limit: the command drops as far as it must.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Bits of LimitResult.acted (per joint).
RATE = 1
SLEW = 2
POSITION = 4
NONFINITE = 8
LIMIT_NAMES = {RATE: "rate", SLEW: "slew", POSITION: "position", NONFINITE: "nonfinite"}


@dataclass(frozen=True)
class LimitParams:
    """Per-joint arrays in model units (rad, mm; per second)."""

    rate_limit: np.ndarray  # |u| bound
    accel: np.ndarray  # slew bound, per s²
    q_min: np.ndarray  # braking targets (the range shrunk by the margin)
    q_max: np.ndarray
    dt: float  # control period, s: each command is held at least this long
    valve_lag_s: float = 0.15
    dead_time_s: float = 0.03
    gain: float = 1.05  # worst-case valve gain (1 + gain error)

    @classmethod
    def from_model(cls, model, dt: float, rate_scale: float = 1.0, ramp_time_s: float = 0.5,
                   valve_lag_s: float = 0.15, dead_time_s: float = 0.03, gain_margin: float = 0.05,
                   margin=None) -> "LimitParams":
        """accel = a_max / ramp_time_s; `margin` (per joint, model units) shrinks the range."""
        rate = np.asarray(model.a_max, float) * rate_scale
        margin = np.zeros(model.n_joints) if margin is None else np.asarray(margin, float)
        return cls(rate_limit=rate, accel=np.asarray(model.a_max, float) / ramp_time_s,
                   q_min=np.asarray(model.q_min, float) + margin, q_max=np.asarray(model.q_max, float) - margin,
                   dt=float(dt), valve_lag_s=float(valve_lag_s), dead_time_s=float(dead_time_s),
                   gain=1.0 + float(gain_margin))

    def stopping_distance(self, u, v, u_prev):
        """Upper bound of the travel in the direction of u (≥ 0 arrays) before the joint stops."""
        return self.gain * (self.valve_lag_s * v + self.dead_time_s * u_prev + self.dt * u + u * u / (2.0 * self.accel))

    def brake_rate(self, room, v, u_prev):
        """The largest u ≥ 0 whose stopping distance fits in `room` (0 where nothing fits)."""
        r = room / self.gain - self.valve_lag_s * v - self.dead_time_s * u_prev
        a, dt = self.accel, self.dt
        with np.errstate(invalid="ignore"):
            u = a * (np.sqrt(dt * dt + 2.0 * np.maximum(r, 0.0) / a) - dt)
        return np.where(r > 0.0, u, 0.0)


@dataclass(frozen=True)
class LimitResult:
    rates: np.ndarray  # what may be sent
    acted: np.ndarray  # int bitmask per joint (RATE | SLEW | POSITION | NONFINITE)
    fault: bool  # a non-finite request: the caller must go to FAULT

    def acted_names(self) -> list[list[str]]:
        return [[n for bit, n in LIMIT_NAMES.items() if int(a) & bit] for a in self.acted]


def enforce(p: LimitParams, request, q, v, u_prev) -> LimitResult:
    """Limit `request` given measured position q, velocity v and the last sent rates u_prev."""
    request = np.asarray(request, dtype=float)
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    u_prev = np.asarray(u_prev, dtype=float)
    n = p.rate_limit.shape[0]
    acted = np.zeros(n, dtype=np.int64)
    if request.shape != (n,) or not np.all(np.isfinite(request)):
        bad = ~np.isfinite(request) if request.shape == (n,) else np.ones(n, bool)
        acted[bad] |= NONFINITE
        return LimitResult(np.zeros(n), acted, True)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v)) and np.all(np.isfinite(u_prev))):
        return LimitResult(np.zeros(n), acted | NONFINITE, True)

    u = np.clip(request, -p.rate_limit, p.rate_limit)
    acted[u != request] |= RATE

    step = p.accel * p.dt
    lo, hi = u_prev - step, u_prev + step
    slewed = np.clip(u, lo, hi)
    acted[slewed != u] |= SLEW
    u = slewed

    # Braking toward each end: the largest allowed rate in that direction.
    up = p.brake_rate(p.q_max - q, np.maximum(v, 0.0), np.maximum(u_prev, 0.0))
    down = p.brake_rate(q - p.q_min, np.maximum(-v, 0.0), np.maximum(-u_prev, 0.0))
    up = np.where(q >= p.q_max, 0.0, up)  # past (or at) a limit: only back into range
    down = np.where(q <= p.q_min, 0.0, down)
    braked = np.clip(u, -down, up)
    acted[braked != u] |= POSITION
    return LimitResult(braked, acted, False)
