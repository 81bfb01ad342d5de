"""The limit layer: the one place that decides which rates are sent (like ros2_control's
joint_limits). Pure: the same inputs give the same output; its state (the deadband compensation's
hysteresis, handed back; the valves' modelled flow the keep-out coasts on, which the daemon keeps
with `valve_flow_after`) is passed in and logged, so a log can replay it.

Order per cycle, per joint:
1. any non-finite request → all zero and `fault` (the daemon goes to FAULT, enable off);
2. |u| ≤ rate_limit (a_max · rate_scale);
3. slew |u − u_prev| ≤ accel · dt, per joint (`per_joint`: each joint's change clipped on its own)
   or along the requested change (`direction`: the whole change scaled by the one factor that
   brings every joint inside its step, so the joints stay coordinated and the bit keeps the
   direction the controller asked for; a large prismatic change clipped alone while the small
   revolute ones pass turns the bit's path, toward the face among other places);
4. position braking: the request is cut so that, if every later command ramps down to zero
   at the slew limit, the joint stops inside [q_min + margin, q_max − margin]. The stopping
   distance bound (for a first-order valve lag τ with dead time T_d, commands held one cycle
   dt) is

       gain · (τ·v⁺ + T_d·u_prev⁺ + dt·u + u²/(2·accel))

   because a first-order lag travels exactly τ·v₀ + ∫c dt beyond its input, and a slew-limited
   ramp from u travels at most u²/(2·accel). Past a limit only motion back into range remains.
   Where the joint is already unable to stop in time (a state the layer never leads into),
   braking wins over the slew limit: the command drops as far as it must;
5. face keep-out (while seeking, before the collar is reached): the command's motion toward the
   face is removed (close to the least change) so the bit's predicted x stays behind the face plane at the
   worst of each joint's own gain error (`toward_face_bound`), coasting on the valves' flow
   as the valve model has it from the rates sent (`committed_travel`), and the whole command scaled where
   the limits keep that from being enough;
6. deadband compensation (the output stage of a hydraulic valve driver): the standard inverse
   deadband u → sign(u)·(d + |u|·(u_max − d)/u_max), engaged with hysteresis so it does not
   chatter at zero; then the final bound of 2–4 again, so no frame exceeds a_max, the slew
   limit or the braking bound whatever the compensation asked.

With `direction` the braking bound (step 4) still assumes each joint can ramp down at its own step;
the slew scaling may ramp a joint slower than that, and then braking's per-joint cut is what slows
it (the position guarantee stands, as the property tests check in both modes; the change's
direction is then not kept). In the keep-out (step 5) the active set ends after one pass where the
slew scales the projected command (every joint then differs from the projection) and the final
scaling covers the rest: still behind the plane, but less of the sideways motion is kept than in
`per_joint`. `ramp_down` is exact for either mode without compensation; with it, under `direction`,
a joint released below its floor jumps to zero without rescaling the others (exact while the
floor is under one slew step, as at the packaged 10 Hz).

Steps 2–4 are written once for numpy and torch (`xp`): the daemon runs them, and so does the
differentiable trainer, so a policy learns with the layer it will meet.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

# Bits of LimitResult.acted (per joint).
RATE = 1
SLEW = 2
POSITION = 4
NONFINITE = 8
KEEP_OUT = 16
COMPENSATED = 32
LIMIT_NAMES = {RATE: "rate", SLEW: "slew", POSITION: "position", NONFINITE: "nonfinite", KEEP_OUT: "keep_out",
               COMPENSATED: "compensated"}


SLEW_MODES = ("per_joint", "direction")  # `limits.slew` in the daemon config

KEEP_OUT_TOLERANCE_MM = 0.01  # predicted travel toward the face the keep-out ignores (rounding, not rock)


# numpy's clip ufunc: what np.clip runs for float arrays with both bounds, without np.clip's Python
# dispatch (~2.5 µs of its ~3; the limit layer clips ~10 times a cycle).
try:
    from numpy._core.umath import clip as _np_clip  # numpy 2
except ImportError:  # numpy 1
    from numpy.core.umath import clip as _np_clip


def _pos(x, xp):
    return xp.where(x > 0, x, x * 0)


@dataclass(frozen=True)
class LimitParams:
    """Per-joint arrays in model units (rad, mm; per second)."""

    rate_limit: np.ndarray  # |u| bound
    accel: np.ndarray  # slew bound, per s²
    q_min: np.ndarray  # braking targets (the range shrunk by the margin)
    q_max: np.ndarray
    dt: float  # control period, s: each command is held at least this long
    lag_s: float = 0.15  # valve lag assumed
    dead_time_s: float = 0.03  # valve dead time + feedback age assumed
    gain: float = 1.05  # worst-case valve gain (1 + gain error)
    slew: str = "per_joint"  # SLEW_MODES

    @classmethod
    def from_model(cls, model, dt: float, rate_scale: float = 1.0, ramp_time_s: float = 0.5,
                   lag_s: float = 0.15, dead_time_s: float = 0.02, feedback_age_s: float = 0.01,
                   gain_error: float = 0.05, margin=None, slew: str = "per_joint") -> "LimitParams":
        """accel = a_max / ramp_time_s; `margin` (per joint, model units) shrinks the range; the
        braking dead time is the valve's plus the age of the feedback the cycle acts on."""
        rate = np.asarray(model.a_max, float) * rate_scale
        margin = np.zeros(model.n_joints) if margin is None else np.asarray(margin, float)
        if slew not in SLEW_MODES:
            raise ValueError(f"slew mode {slew!r} is not one of {', '.join(SLEW_MODES)}")
        return cls(rate_limit=rate, accel=np.asarray(model.a_max, float) / ramp_time_s,
                   q_min=np.asarray(model.q_min, float) + margin, q_max=np.asarray(model.q_max, float) - margin,
                   dt=float(dt), lag_s=float(lag_s), dead_time_s=float(dead_time_s) + float(feedback_age_s),
                   gain=1.0 + float(gain_error), slew=slew)

    CONFIG_SECTIONS = ("limits", "actuator")  # the daemon config sections from_config reads (and timing's rate)

    @classmethod
    def from_config(cls, config, model) -> "LimitParams":
        """The daemon config's limits (`limits:`) and valve assumptions (`actuator:`), at its control period."""
        lim, act = config.limits, config.actuator
        margin = np.where(model.prismatic, lim["position_margin_mm"], np.deg2rad(lim["position_margin_deg"]))
        return cls.from_model(model, config.dt, rate_scale=lim["rate_scale"], ramp_time_s=lim["ramp_time_s"],
                              lag_s=act["lag_s"], dead_time_s=act["dead_time_s"], feedback_age_s=act["feedback_age_s"],
                              gain_error=act["gain_error"], margin=margin, slew=lim["slew"])

    def to(self, convert) -> "LimitParams":
        """The same limits with the arrays converted (e.g. to torch tensors for training)."""
        return replace(self, rate_limit=convert(self.rate_limit), accel=convert(self.accel),
                       q_min=convert(self.q_min), q_max=convert(self.q_max))

    @property
    def slew_step(self):
        """The most a sent rate may change in one cycle (per joint): accel · dt."""
        return self.accel * self.dt

    def stopping_distance(self, u, v, u_prev):
        """Upper bound of the travel in the direction of u (≥ 0 arrays) before the joint stops."""
        return self.gain * (self.lag_s * v + self.dead_time_s * u_prev + self.dt * u + u * u / (2.0 * self.accel))

    def brake_rate(self, room, v, u_prev, xp=np):
        """The largest u ≥ 0 whose stopping distance fits in `room` (0 where nothing fits)."""
        r = room / self.gain - self.lag_s * v - self.dead_time_s * u_prev
        a, dt = self.accel, self.dt
        u = a * (xp.sqrt(dt * dt + 2.0 * _pos(r, xp) / a) - dt)
        return xp.where(r > 0.0, u, u * 0)

    def braking_band(self, q, v, u_prev, xp=np):
        """(down, up): the largest allowed rate toward each end (≥ 0); 0 past (or at) a limit."""
        up = self.brake_rate(self.q_max - q, _pos(v, xp), _pos(u_prev, xp), xp)
        down = self.brake_rate(q - self.q_min, _pos(-v, xp), _pos(-u_prev, xp), xp)
        return xp.where(q <= self.q_min, down * 0, down), xp.where(q >= self.q_max, up * 0, up)


def slew_limit(p: LimitParams, rated, u_prev, xp=np):
    """Step 3 (`p.slew`): within u_prev ± accel·dt per joint. Either way every joint's change is at
    most its step and at most what was asked; `direction` also keeps the change's direction, and
    leaves a change already inside every step exactly as asked. Rows of a batch are scaled apart."""
    step = p.slew_step
    if p.slew == "per_joint":
        clip = _np_clip if xp is np else xp.clip
        return clip(rated, u_prev - step, u_prev + step)
    change = rated - u_prev
    worst = xp.amax(xp.abs(change) / step, axis=-1, keepdims=True)  # > 1: some joint asks more than its step
    over = worst > 1.0
    scale = xp.where(over, worst, worst * 0 + 1.0)  # no division by 0 in the branch not taken (torch's gradient)
    return xp.where(over, u_prev + change / scale, rated)


def bound(p: LimitParams, u, q, v, u_prev, xp=np, band=None):
    """Steps 2–4 on finite inputs: rate, slew, braking. Returns (rate-bounded, slewed, braked).
    `band`: `p.braking_band(q, v, u_prev)` when the caller has it (it depends on the state, not
    on u: `enforce` bounds up to n + 2 commands a cycle against one band)."""
    clip = _np_clip if xp is np else xp.clip
    rated = clip(u, -p.rate_limit, p.rate_limit)
    slewed = slew_limit(p, rated, u_prev, xp)
    down, up = p.braking_band(q, v, u_prev, xp) if band is None else band
    return rated, slewed, clip(slewed, -down, up)


@dataclass(frozen=True)
class KeepOut:
    """The face plane for this cycle: the bit's x must stay ≤ x_limit_mm (SEEKING, collar not reached).
    `tip_x_mm` and `jacobian_x` (∂x/∂q, per joint) are the bit's at the measured posture; `committed`
    each joint's travel still to come from the rates already sent (`committed_travel`)."""

    x_limit_mm: float
    tip_x_mm: float
    jacobian_x: np.ndarray
    committed: np.ndarray


def face_keep_out(p: LimitParams, output: dict, model, collar_x_mm: float, pose, collar_error_mm: float, start_tip_x_mm: float,
                  valve_flow, u_prev) -> KeepOut | None:
    """This cycle's keep-out (the daemon's, `boomd eval --backend guarded`'s, and the labels of `learn.bptt
    --keep-out-weight`): while still farther than
    `output.keep_out_until_mm` from the collar, the face plane x = collar x (or the bit's x at the start
    of the seek, if it began past it), counting the travel the valves' flow and the last rates sent
    still owe; None when `output.keep_out` is off or the posture is unknown."""
    from boomd.kinematics import tip_x_jacobian_from_frames
    from boomd.task import face_plane_x_mm

    if not output["keep_out"] or pose is None or collar_error_mm <= output["keep_out_until_mm"]:
        return None
    return KeepOut(x_limit_mm=float(face_plane_x_mm(float(collar_x_mm), start_tip_x_mm)), tip_x_mm=float(pose.tip_mm[0]),
                   jacobian_x=tip_x_jacobian_from_frames(model, pose.frames), committed=committed_travel(p, valve_flow, u_prev))


def toward_face_bound(p: LimitParams, jacobian_x, d) -> float:
    """The most the bit's x can grow for joint motions d (or rates: then mm/s), over every draw of the
    joints' flow gains within 1 ± gain error, each joint's its own: Σ J·d + e·Σ|J·d|. During a sweep
    along the face the joints' x motions cancel (100–180 mm/s of them to ~0 at the plane); one gain
    for all, as braking may assume for a single joint, leaves a few per cent of that uncancelled, and
    the bit crept up to 0.8 mm past the plane with the keep-out acting."""
    along = jacobian_x * d
    return float(along.sum() + (p.gain - 1.0) * np.abs(along).sum())


def nominal_valves(p: LimitParams, n: int):
    """The joint node's valve model (boomd.actuator) as the daemon assumes it: its lag and dead time
    (+ feedback age), unit gain (the gain error is the bound's), no deadband, no saturation."""
    from boomd import actuator

    return actuator.ValveDraw(gain=np.ones(n), deadband=np.zeros(n), limit=np.full(n, np.inf),
                              lag_s=np.full(1, p.lag_s), dead_time_s=np.full(1, p.dead_time_s))


def valve_flow_after(p: LimitParams, valves, sent, u_prev, flow) -> np.ndarray:
    """The valves' flow one period after `sent` arrived (u_prev drove them before): what the next
    cycle's keep-out coasts on. The rates sent, not the encoders' velocities, which carry noise of
    several mm/s at the bit and would hold a seek still."""
    from boomd import actuator

    return actuator.control_step(np.asarray(sent, float), np.asarray(u_prev, float), flow, valves, p.dt)[1]


def committed_travel(p: LimitParams, flow, u_prev) -> np.ndarray:
    """Each joint's travel still to come were every later command zero: τ·flow + T_d·u_prev (exact for
    the valve model's first-order lag behind its dead time: the last rate sent still drives the
    spool for T_d, and a lag travels τ times its flow beyond its input). While the keep-out cuts a
    seek's rates the flow lags above the last rate sent; coasting on that rate let the bit past."""
    return p.lag_s * np.asarray(flow, float) + p.dead_time_s * np.asarray(u_prev, float)


def keep_out_horizon_s(p: LimitParams) -> float:
    """How long the keep-out counts this cycle's command as acting: its period (exact, were every
    later command zero), plus T_d + τ for the later commands the slew limit lets down only gradually."""
    return p.dt + p.dead_time_s + p.lag_s


def keep_out_reach_mm(p: LimitParams, jacobian_x, u, committed):
    """An upper bound on how far toward the face the keep-out predicts the bit to travel (its coast
    and its horizon under u, at the worst gains), over leading batch axes: where the room to the
    plane is larger the keep-out leaves u alone, so the trainer's labels skip those rollouts."""
    coast = np.abs(jacobian_x * committed).sum(-1)
    push = keep_out_horizon_s(p) * np.abs(jacobian_x * u).sum(-1)
    return p.gain * (coast + push)


def keep_out_scale(p: LimitParams, k: KeepOut, u) -> float:
    """The largest s in [0, 1] such that the bit's predicted x under s·u stays behind the plane: the
    bit travels its committed motion and keep_out_horizon_s · ẋ(u), each at the worst of the gains
    (`toward_face_bound`, positively homogeneous in u, so scaling is exact)."""
    coast = max(toward_face_bound(p, k.jacobian_x, k.committed), 0.0)
    push = keep_out_horizon_s(p) * toward_face_bound(p, k.jacobian_x, u)
    room = k.x_limit_mm - k.tip_x_mm - coast
    if push <= 0.0 or room >= push - KEEP_OUT_TOLERANCE_MM:
        return 1.0
    return max(room, 0.0) / push


def keep_out_project(p: LimitParams, k: KeepOut, u, free=None):
    """The command with only its excess motion toward the face removed (close to the least change in
    units of a_max; exactly that while no joint's direction along x flips): sideways motion along the face goes on, so a seek that starts on the plane (the last
    hole's collar) is not frozen, as scaling the whole command would freeze it. The bound is linear
    once each joint's worst gain is chosen (1 + e where it moves the bit toward the face, 1 − e where
    away); a projection only moves joints away from the face, so a joint's choice changes at most once
    (toward → away, where the linear bound was too low): re-projected then, at most once per joint."""
    horizon = keep_out_horizon_s(p)
    allowed = (k.x_limit_mm - k.tip_x_mm - max(toward_face_bound(p, k.jacobian_x, k.committed), 0.0)) / horizon
    # Past the plane already (allowed < 0: noise, gravity, a seek that began there): back toward it.
    # Aim a hair inside (KEEP_OUT_TOLERANCE_MM) so that clipping to the limits rarely pushes it back out.
    target = allowed - KEEP_OUT_TOLERANCE_MM / horizon
    e = p.gain - 1.0
    projected = u
    for _ in range(u.shape[0] + 1):
        worst = k.jacobian_x * np.where(k.jacobian_x * projected > 0.0, 1.0 + e, 1.0 - e)  # ∂(bound)/∂u here
        jn = worst * p.rate_limit  # ∂(bound)/∂(u / rate_limit)
        if free is not None:
            jn = np.where(free, jn, 0.0)  # only these joints may change
        excess = float(worst @ projected) - target
        reach = float(jn @ jn)
        if excess <= 1e-12 * (abs(target) + 1.0) or reach <= 1e-18:  # within the bound, or no free joint moves x
            break
        step = projected - excess * jn * p.rate_limit / reach
        if np.array_equal(step, projected):  # the excess is rounding at this size of J·u: nothing left to remove
            break
        projected = step
    return projected


def packaged_output_stage(model, dt: float, settings=()) -> "tuple[LimitParams, Compensation | None]":
    """The limit layer and deadband compensation of the packaged daemon config: what a policy runs
    behind (the trainer's loop, `boomd eval --backend limited`), at its control period `dt`;
    `settings` (`SECTION.KEY=VALUE`, as `boomd demo --set`) for a run that varies one of them."""
    from boomd.config import load_config, with_settings
    from boomd.errors import BoomdError

    config = load_config(None)
    if settings:
        config = with_settings(config, list(settings))
    if abs(config.dt - dt) > 1e-12:
        raise BoomdError(f"stepping at {1 / dt:g} Hz but the packaged daemon config runs at {1 / config.dt:g} Hz")
    return LimitParams.from_config(config, model), Compensation.from_config(config, model)


def calibrated_deadband(config, model) -> np.ndarray:
    """Each joint's valve deadband as the daemon config's `actuator.deadband_fraction` calibrates it
    (joint units per s; one value or one per joint). A fraction of the valve's full flow, a_max: it
    is the valve's, so `limits.rate_scale` (how fast the daemon may go) leaves it as it is; scaled
    with it, a commissioning run at half speed lifted small commands only half-way past it."""
    deadband = np.asarray(config.actuator["deadband_fraction"], float) * model.a_max
    return np.broadcast_to(deadband, (model.n_joints,)).copy()


@dataclass(frozen=True)
class Compensation:
    """Per-joint inverse deadband (joint units per s): `floor` = calibrated deadband · (1 + margin);
    engage when |u| ≥ `engage`, release below `release` (release < engage: the hysteresis)."""

    floor: np.ndarray
    engage: np.ndarray
    release: np.ndarray

    @classmethod
    def from_config(cls, config, model) -> "Compensation | None":
        """The daemon config's `output:` compensation (None when off), on its `actuator.deadband_fraction`."""
        out = config.output
        if not out["deadband_compensation"]:
            return None
        return cls.from_calibration(calibrated_deadband(config, model), out["compensation_margin"],
                                    out["engage_fraction"], out["release_fraction"])

    def to(self, convert) -> "Compensation":
        return Compensation(convert(self.floor), convert(self.engage), convert(self.release))

    @classmethod
    def from_calibration(cls, deadband, margin: float, engage_fraction: float, release_fraction: float) -> "Compensation":
        floor = np.asarray(deadband, float) * (1.0 + margin)
        return cls(floor=floor, engage=engage_fraction * floor, release=release_fraction * floor)


def compensate(c: Compensation, u, engaged, rate_limit, xp=np, straight_through: bool = False):
    """(output, engaged'): engaged ∈ {−1, 0, +1} per joint; a joint engages in u's direction once
    |u| ≥ engage and stays until |u| < release or u reverses. `straight_through` (torch training):
    the forward value is exact, the gradient is the lifted line's slope everywhere."""
    sign, mag = xp.sign(u), xp.abs(u)
    stay = (engaged != 0) & (sign == engaged) & (mag >= c.release)
    new = xp.where(stay, engaged, xp.where(mag >= c.engage, sign, sign * 0))
    slope = (rate_limit - c.floor) / rate_limit
    lifted = sign * c.floor + u * slope
    out = xp.where(new != 0, lifted, u * 0)
    if xp is np:
        return out, new.astype(np.int64)
    if straight_through:
        out = out.detach() + (u - u.detach()) * slope
    return out, new.detach()


def ramp_down(p: LimitParams, compensation: "Compensation | None", u_prev) -> np.ndarray:
    """What the output stage sends, cycle after cycle, if every request from now on is zero: the
    slew limit ramps the rates down by accel·dt a cycle (`direction`: all together, each by its
    share of the slowest joint's ramp) and the compensation lifts each step of a
    joint still engaged (it was moving: engaged in its direction); braking only cuts a rate further
    and is left out. Rows (K, n), the last one zero (none when u_prev is zero).

    The daemon slews each step from the last *lifted* rate, so its lift carries on into the next
    steps; here each step's lift is taken on the bare ramp, which leaves out about half the lift's
    extra travel (~4 % of the ramp's at full rate) and costs a few array operations instead of a
    loop of them: this runs every cycle (`boomd bench cycle`). Where the boom would really stop is
    this ramp through the valves (the finish stage's prediction)."""
    u = np.asarray(u_prev, float)
    step = p.slew_step
    if not u.any():
        return np.zeros((0, u.shape[0]))
    ratio = float(np.max(np.abs(u) / step))  # cycles the slowest joint needs, in slew steps
    k = np.arange(1, int(np.ceil(ratio - 1e-12)) + 1, dtype=float)[:, None]
    if p.slew == "direction":  # every joint down together, in as many cycles as the slowest needs
        slewed = u * np.maximum(1.0 - k / ratio, 0.0)
    else:
        slewed = np.sign(u) * np.maximum(np.abs(u) - k * step, 0.0)
    if compensation is None:
        return slewed
    lifted, _ = compensate(compensation, slewed, np.broadcast_to(np.sign(u).astype(np.int64), slewed.shape), p.rate_limit)
    return np.where(lifted != 0.0, lifted, slewed)  # a released step keeps the bare slew (the final bound's floor)


@dataclass(frozen=True)
class LimitResult:
    rates: np.ndarray  # what may be sent
    acted: np.ndarray  # int bitmask per joint (RATE | SLEW | POSITION | NONFINITE | KEEP_OUT | COMPENSATED)
    fault: bool  # a non-finite request: the caller must go to FAULT
    engaged: np.ndarray | None = None  # the compensation's hysteresis state after this cycle

    def acted_names(self) -> list[list[str]]:
        names = LIMIT_NAMES.items()
        return [[n for bit, n in names if a & bit] for a in np.asarray(self.acted).tolist()]  # Python ints: cheaper


def enforce(p: LimitParams, request, q, v, u_prev, keep_out: KeepOut | None = None,
            compensation: Compensation | None = None, engaged=None) -> LimitResult:
    """Limit `request` given measured position q, velocity v and the last sent rates u_prev."""
    request = np.asarray(request, dtype=float)
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    u_prev = np.asarray(u_prev, dtype=float)
    n = p.rate_limit.shape[0]
    acted = np.zeros(n, dtype=np.int64)
    engaged = np.zeros(n, dtype=np.int64) if engaged is None else np.asarray(engaged, dtype=np.int64)
    if request.shape != (n,) or not np.isfinite(request).all():
        bad = ~np.isfinite(request) if request.shape == (n,) else np.ones(n, bool)
        acted[bad] |= NONFINITE
        return LimitResult(np.zeros(n), acted, True, np.zeros(n, dtype=np.int64))
    if not (np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(u_prev).all()):
        return LimitResult(np.zeros(n), acted | NONFINITE, True, np.zeros(n, dtype=np.int64))

    band = p.braking_band(q, v, u_prev)
    rated, slewed, u = bound(p, request, q, v, u_prev, band=band)
    acted[rated != request] |= RATE
    acted[slewed != rated] |= SLEW
    acted[u != slewed] |= POSITION
    if keep_out is not None and keep_out_scale(p, keep_out, u) < 1.0:
        # Off the face, then back inside the limits; a joint the limits clip keeps its bound and the
        # others take the rest of the correction (an active set: at most one pass per joint).
        kept, free = u, np.ones(n, bool)
        for _ in range(n + 1):
            wanted = keep_out_project(p, keep_out, kept, free)
            if wanted is kept:
                break
            clipped = bound(p, wanted, q, v, u_prev, band=band)[2]
            free &= clipped == wanted
            kept = clipped
        kept = kept * keep_out_scale(p, keep_out, kept)  # ... and scaled where that is not enough
        acted[kept != u] |= KEEP_OUT
        u = kept
    if compensation is not None:
        lifted, engaged = compensate(compensation, u, engaged, p.rate_limit)
        _, _, final = bound(p, lifted, q, v, u_prev, band=band)
        if keep_out is not None and keep_out_scale(p, keep_out, final) < 1.0:
            final, engaged = u, np.zeros(n, dtype=np.int64)  # the lift may not push the bit into the face
        acted[final != u] |= COMPENSATED
        u = final
    return LimitResult(u, acted, False, engaged)
