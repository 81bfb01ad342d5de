"""The last millimetre: a fine-positioning stage after any controller's approach.

Through the real valves a joint cannot move less than one control period at the smallest rate
that passes its deadband (the output stage's compensation floor): about 0.2 mrad for the boom's
revolute joints, 1.5 mm at the bit for the swing joint. A controller that spreads its last
correction over all eight joints (resolved-rate by a_max, a policy by what it learned) therefore
dithers a millimetre or more around the hole. The boom is redundant: the telescope, the feed
extension and the feed roll (its 300 mm offset turns the feed's axis sideways without turning its
direction) move the bit by some 0.05 mm per smallest pulse. Near the hole this stage plans each
correction with the joints whose smallest pulse is worth sending and leaves the rest still:

- it predicts where the boom will settle: the measured posture (blended with the nominal actuator
  model's displacement, so one count of encoder noise is not taken for motion) plus what the boom
  will still travel if the commands fell to zero now: the output stage ramps the sent rates down
  (the slew limit, a_max / ramp_time a second, each step lifted by the deadband compensation:
  `boomd.limits.ramp_down`), the valves carry the flow on through their dead time and lag
  (`boomd.actuator`, the daemon's `actuator:` section, the commands actually sent). Without the
  ramp a handover at speed is planned from a point the boom then overshoots, and the first
  corrections push the wrong way;
- it solves the collar and toe errors at that posture by least squares, weighted, while the error
  is larger than a few of the coarse joints' pulses (`coarse_above_mm`), by each joint's speed
  (a_max, as resolved-rate: the fine joints alone would take many cycles over a centimetre), and
  below that by each joint's motion at the bit; it drops, one at a time, the joint whose share is
  under half its smallest pulse (that motion would be all rounding), solving again with the rest;
- it sends each kept joint its share (at least the smallest pulse) so that the output stage's
  compensation sends exactly that rate;
- when no joint's share is worth a pulse on its own but the boom is still outside the daemon's
  precision tolerances (`alignment.precision_*`), it chooses whole pulses instead: of every
  combination of at most one smallest pulse per joint (either way), the one that leaves the least
  error, measured against those tolerances. Two coarse joints pulsed against each other make a
  move finer than either (near home a vertical millimetre: the lift one way, the feed tilt the
  other), which rounding each share on its own misses; without it the boom stalled a millimetre
  out, for good;
- when neither helps and the boom is still outside those tolerances, it repositions: a joint parked
  in its braking band (at a range end the hole needs: T012 of the held-out plan wants the telescope
  and the feed extension at their lower ends) leaves the rest only second-order authority over the
  error, so no linear step is worth a pulse. It solves the hole exactly by bounded least squares
  from the settled posture, inside the braking margins (`boomd.ik.solve_batch`), and drives every
  joint there at once, arriving together; then the shares take over again, with every joint free.
  Without it the boom stood 4 mm off until the seek's time limit;
- nothing once no pulse, no combination of pulses and no reachable posture would help.

It also takes over from an approach that has stalled outside the entry radii: for `STALL_S` every
rate sent below `QUIET_FRACTION` of a_max and the predicted error no `PROGRESS_MM` better. A policy can
settle on such a fixed point (v7 on T009 of the held-out HIL plan with compensation off: 70 mm out,
every rate within 3 % of a_max, mostly inside the deadband, until the seek's time limit); the stage's
coarse solve (shared by speed) brings it in and finishes. A controller moving at speed is never taken
over, however long its error grows (ik-synchronized's joint-space paths do for 30 s), nor one that
holds still on purpose (an IK planner that found no posture says so in its `failure`).

Approach (the inner controller) and finish switch by the predicted errors, with hysteresis (back to
the approach past twice the entry radii).
State: the model flow and the blended posture, both functions of the cycles since the seek began
(the feedback and the rates sent), so a replay of the log from the seek's first cycle reproduces it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from boomd import actuator
from boomd.controllers.base import Controller
from boomd.ik import solve_batch, task_error
from boomd.kinematics import frames, jacobian_from_frames
from boomd.limits import ramp_down

SUFFIX = "+finish"  # the wrapped controller's name: `resolved-rate+finish` (the log's metadata, replay)
DAMPING = 0.1  # the least squares' damping, relative to the weighted Jacobian's RMS singular value
REPOSITIONS_PER_SEEK = 3  # a seek that stalls again after this many moves stands still (its time limit ends it)
STALL_S = 2.0  # an approach quiet and without progress for this long is taken over (module docstring)
QUIET_FRACTION = 0.05  # "quiet": every sent rate below this fraction of its a_max
PROGRESS_MM = 1.0  # progress: the predicted error (the larger of collar and toe) this much below its best


@dataclass(frozen=True)
class FinishParams:
    """The daemon config's `finish:` section (its meanings are documented in the packaged boomd.yaml)."""

    enter_collar_mm: float  # finish once the predicted collar error is within this ...
    enter_toe_mm: float  # ... and the toe error within this; back to the approach past 2×
    gain: float  # fraction of the predicted correction sent per cycle (the valves' gain is off by ±5 %)
    blend: float  # weight of each new encoder reading in the blended posture
    done_collar_mm: float  # nothing is sent while the predicted errors are within these
    done_toe_mm: float
    max_rate_fraction: float  # the finish's rates stay within this fraction of a_max
    coarse_above_mm: float  # above this predicted error the correction is shared by speed, within it by fineness


class Finisher(Controller):
    """`inner` until the bit is near the hole, then the fine-positioning stage (module docstring)."""

    def __init__(self, model, inner: Controller, params: FinishParams, *, dt: float, lag_s: float, dead_time_s: float,
                 feedback_age_s: float, deadband, min_rate, lower, upper, output_stage, accept_mm, request_for=None):
        super().__init__(model)
        self.inner, self.p, self.dt = inner, params, float(dt)
        self.name = inner.name + SUFFIX
        n = model.n_joints
        # The nominal valves (gain 1, calibrated deadband): what the daemon believes it commands.
        self.valves = actuator.ValveDraw(gain=np.ones(n), deadband=np.broadcast_to(np.asarray(deadband, float), (n,)).copy(),
                                         limit=np.asarray(model.a_max, float).copy(), lag_s=np.array([float(lag_s)]),
                                         dead_time_s=np.array([float(dead_time_s)]))
        self.feedback_age_s = float(feedback_age_s)
        self.min_rate = np.broadcast_to(np.asarray(min_rate, float), (n,)).copy()  # smallest rate the output stage sends
        self.pulse = self.min_rate * self.dt  # the smallest move each joint can make (joint units)
        self.request_for = request_for  # sent rate → the request that makes the output stage send it (None: itself)
        # (LimitParams, Compensation | None): the daemon's output stage, whose ramp-down a stop from
        # here really sends (boomd.limits.ramp_down).
        self.output_stage = output_stage
        # Where the limit layer's position braking holds a joint (range less its margin), less one
        # cycle at the stage's top rate: a joint asked past it would not move, and the rest would wait on it.
        self.top_step = self.p.max_rate_fraction * np.asarray(model.a_max, float) * self.dt  # joint units per cycle
        self.lower = np.asarray(lower, float) + self.top_step
        self.upper = np.asarray(upper, float) - self.top_step
        self.half_pulse = 0.5 * np.maximum(self.pulse, 1e-12)  # a move below this on a joint is rounding
        # (collar, toe) mm: the daemon's ALIGNED tolerances, against which whole-pulse combinations are
        # judged; every combination of -1, 0 or +1 smallest pulse per joint, the still one first.
        self.accept_mm = (float(accept_mm[0]), float(accept_mm[1]))
        self._combinations = np.array(sorted(itertools.product((-1.0, 0.0, 1.0), repeat=n),
                                             key=lambda c: sum(map(abs, c))))
        self.reset(None, None)

    @property
    def policy(self):  # the daemon logs a policy's identity through the controller
        return getattr(self.inner, "policy", None)

    def trained_behind(self) -> dict:
        return self.inner.trained_behind()

    def describe(self) -> dict:
        return {**self.inner.describe(), "name": self.name, "finish": "on", "finish_enter_mm":
                f"{self.p.enter_collar_mm:g}/{self.p.enter_toe_mm:g}"}

    def reset(self, q, hole) -> None:
        if q is not None:
            self.inner.reset(q, hole)
        n = self.model.n_joints
        self.flow = np.zeros(n)  # the nominal valves' flow now (joint units per s)
        self.sent_before = np.zeros(n)  # the command before `previous` (what drove the dead time)
        self.q_est = None if q is None else np.asarray(q, float).copy()
        self.finishing = False
        self.done = False
        self.target = None  # the posture a reposition drives to (None: the shares decide)
        self.repositions = 0
        self.nothing_from = None  # the posture a reposition solve last found nothing to send from
        self.still_cycles = 0  # consecutive quiet approach cycles without progress
        self.stall_best_mm = np.inf
        self.rescuing = False  # finishing because the approach stalled (no hand-back until within the entry radii)

    # --- the valves' state -------------------------------------------------------------------

    def _advance(self, previous):
        """Move the model over the period that `previous` (the rates sent last cycle) drove."""
        d, self.flow = actuator.control_step(previous, self.sent_before, self.flow, self.valves, self.dt)
        self.sent_before = previous.copy()
        return d

    def pending(self, previous):
        """Displacement still to come if the requests fell to zero now: the output stage ramps the
        sent rates down (`boomd.limits.ramp_down`: slew limit, compensation lift), each ramp step
        arriving after the valves' dead time. A first-order lag travels τ·v₀ + ∫input dt past any
        input, so the sum needs no simulation: τ·flow + dead time on `previous` + dt per ramp step."""
        v = self.valves
        ramp = ramp_down(*self.output_stage, previous)
        carried = v.dead_time_s * actuator.target_flow(previous, v) + self.dt * actuator.target_flow(ramp, v).sum(0)
        return v.lag_s * self.flow + carried

    # --- the cycle -----------------------------------------------------------------------------

    def command(self, q, hole, pose=None, previous=None):
        q = np.asarray(q, float)
        previous = np.zeros_like(q) if previous is None else np.asarray(previous, float)
        moved = self._advance(previous)
        measured = q + self.flow * self.feedback_age_s  # the reading is one feedback age old
        self.q_est = measured.copy() if self.q_est is None else self.q_est + moved + self.p.blend * (measured - self.q_est - moved)
        settled_q = self.q_est + self.pending(previous)
        f = frames(self.model, settled_q[None])
        err = task_error(f, hole.collar_mm, hole.toe_mm, hole.length_mm)[0]
        collar, toe = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        p = self.p
        within_entry = collar <= p.enter_collar_mm and toe <= p.enter_toe_mm
        self.rescuing = self.rescuing and not within_entry
        if self.finishing and self.target is None and not self.rescuing and (collar > 2 * p.enter_collar_mm or toe > 2 * p.enter_toe_mm):
            self.finishing = False
        elif not self.finishing and within_entry:
            self.finishing, self.done = True, False
        elif not self.finishing and self._approach_stalled(previous, max(collar, toe)):
            self.finishing, self.rescuing, self.done, self.still_cycles = True, True, False, 0
        if not self.finishing:
            return self.inner.command(q, hole, pose=pose, previous=previous)
        # Done within done_*; once done, it waits until the errors pass twice that (so one count of
        # encoder noise does not restart it, and the boom settles for the daemon's hold).
        factor = 2.0 if self.done else 1.0
        self.done = self.target is None and collar <= factor * p.done_collar_mm and toe <= factor * p.done_toe_mm
        if self.done:
            return np.zeros_like(q)
        rates = self.toward(settled_q) if self.target is not None else None
        if rates is None:  # no reposition under way (or it has arrived): the shares
            jac = jacobian_from_frames(self.model, f, np.array([float(hole.length_mm)]))[0]  # only when finishing
            rates = self.fine_rates(err, jac, settled_q)
            if not rates.any() and not self._within_tolerances(err) and self.repositions < REPOSITIONS_PER_SEEK:
                self.target = self.reposition_target(settled_q, hole)
                rates = self.toward(settled_q) if self.target is not None else rates
                self.repositions += self.target is not None
        return rates if self.request_for is None else self.request_for(rates)

    def _approach_stalled(self, previous, error_mm: float) -> bool:
        """The approach has sent only quiet rates for STALL_S without getting PROGRESS_MM closer (and
        the inner controller does not say it holds still on purpose)."""
        quiet = bool(np.all(np.abs(previous) < QUIET_FRACTION * np.asarray(self.model.a_max, float)))
        if not quiet or error_mm < self.stall_best_mm - PROGRESS_MM:
            self.stall_best_mm, self.still_cycles = error_mm, 0
        else:
            self.still_cycles += 1
        return self.still_cycles * self.dt >= STALL_S and getattr(self.inner, "failure", None) is None

    # --- repositioning ------------------------------------------------------------------------

    def _within_tolerances(self, err) -> bool:
        return bool(np.linalg.norm(err[:3]) <= self.accept_mm[0] and np.linalg.norm(err[3:]) <= self.accept_mm[1])

    def reposition_target(self, q, hole):
        """A posture on the hole inside the braking margins, from the least-squares path that starts at
        q; None when there is none, or it is within half a pulse of q on every joint (nothing to send)."""
        if self.nothing_from is not None and np.all(np.abs(q - self.nothing_from) < self.half_pulse):
            return None  # the same posture as the last solve that found nothing: not again every cycle
        self.nothing_from = np.asarray(q, float).copy()
        found, collar, toe, _ = solve_batch(self.model, hole.collar_mm, hole.toe_mm, np.asarray(q, float)[None],
                                            lower=self.lower, upper=self.upper)
        if not (collar[0] <= self.p.done_collar_mm and toe[0] <= self.p.done_toe_mm):
            return None
        if not np.any(np.abs(found[0] - q) >= self.half_pulse):
            return None
        self.nothing_from = None
        return found[0]

    def toward(self, q):
        """Rates (sent) that bring every joint from the (settled) posture q to the target together, at
        most the stage's top rate; None (and the target dropped) once every joint is within half a pulse."""
        remaining = self.target - np.asarray(q, float)
        moving = np.abs(remaining) >= self.half_pulse
        if not moving.any():
            self.target = None
            return None
        cycles = max(1.0, float(np.ceil(np.max(np.abs(remaining) / self.top_step))))
        rates = self.p.gain * remaining / (cycles * self.dt)
        return np.where(moving, np.sign(rates) * np.maximum(np.abs(rates), self.min_rate), 0.0)

    def _into_band(self, q, step) -> np.ndarray:
        """Per joint: the move `step` from q ends in the braking band, moving further into it."""
        return ((q + step > self.upper) & (step > 0)) | ((q + step < self.lower) & (step < 0))

    def fine_rates(self, err, jac, q=None) -> np.ndarray:
        """Rates (sent) for the correction `err` (collar − tip, toe − preview) with Jacobian `jac`,
        from the (settled) posture q: joints whose share is under half a pulse, or that would be
        driven into their braking band, are left still and the rest solve it."""
        n = self.model.n_joints
        reach = np.linalg.norm(jac, axis=0)  # mm at the bit (both points) per unit of each joint
        if max(np.linalg.norm(err[:3]), np.linalg.norm(err[3:])) > self.p.coarse_above_mm:
            weight = np.asarray(self.model.a_max, float)  # by speed: the fine joints alone are slow at this size
        else:
            weight = 1.0 / np.maximum(reach, 1e-9)  # by fineness: the joints with the smallest pulse at the bit
        pulse = np.maximum(self.pulse, 1e-12)  # a joint with no deadband: any share is worth it
        weighted = jac * weight  # each column once; a solve takes the active ones
        gain = self.p.gain
        active = np.ones(n, bool)
        step = np.zeros(n)
        for _ in range(n):
            step = np.zeros(n)
            cols = weighted[:, active]
            # Damped least squares (as resolved-rate): near a singular posture a weak direction is
            # approached over several cycles instead of with a huge, badly linearised step.
            jjt = cols @ cols.T
            damping = (DAMPING ** 2) * np.trace(jjt) / jjt.shape[0] + 1e-12
            jjt.flat[:: jjt.shape[0] + 1] += damping  # + damping·I, in place
            step[active] = weight[active] * (cols.T @ np.linalg.solve(jjt, err)) * gain
            if q is not None:
                blocked = active & self._into_band(q, step)
                if blocked.any():
                    active &= ~blocked
                    if not active.any():
                        break
                    continue
            share = np.abs(step) / pulse
            weak = active & (share < 0.5)
            if not weak.any():
                break
            active[np.flatnonzero(weak)[np.argmin(share[weak])]] = False
            if not active.any():
                break
        if not active.any():
            return self.pulse_combination(err, jac, q)
        rates = step / self.dt
        peak = float(np.max(np.abs(rates) / (self.p.max_rate_fraction * self.model.a_max)))
        if peak > 1.0:
            rates = rates / peak  # a large correction: its direction kept, spread over more cycles
        return np.where(active, np.sign(rates) * np.maximum(np.abs(rates), self.min_rate), 0.0)

    def pulse_combination(self, err, jac, q=None) -> np.ndarray:
        """Rates (sent) of the whole-pulse combination that leaves the least error, judged against the
        daemon's precision tolerances (the larger of collar/tolerance and toe/tolerance); nothing when
        the boom is within them already or no combination is a quarter better than standing still."""
        n = self.model.n_joints
        tol_sq = np.square(self.accept_mm)

        def badness_sq(residual):  # (k, 6) → (k,): the ALIGNED rule's margin, squared (1 at the tolerance)
            collar = np.einsum("ij,ij->i", residual[:, :3], residual[:, :3]) / tol_sq[0]
            toe = np.einsum("ij,ij->i", residual[:, 3:], residual[:, 3:]) / tol_sq[1]
            return np.maximum(collar, toe)

        err = np.asarray(err, float)
        now = float(badness_sq(err[None])[0])
        if now <= 1.0:
            return np.zeros(n)
        combos = self._combinations
        cost = badness_sq(err[None] - combos @ (jac * self.pulse).T)
        if q is not None:  # a pulse into a joint's braking band would not move it
            no_up, no_down = self._into_band(q, self.pulse), self._into_band(q, -self.pulse)
            if no_up.any() or no_down.any():
                cost[np.any((combos[:, no_up] > 0), axis=1) | np.any((combos[:, no_down] < 0), axis=1)] = np.inf
        best = int(np.argmin(cost))  # the first of equals: the fewest joints moving
        if not cost[best] < 0.75 ** 2 * now:
            return np.zeros(n)
        return combos[best] * self.min_rate


def wrap(controller: Controller, config, model) -> Controller:
    """The daemon config's `finish:` stage around `controller` (itself when finish.enabled is false)."""
    f = config.finish
    if not f["enabled"]:
        return controller
    from boomd.limits import Compensation, LimitParams, calibrated_deadband

    a = config.actuator
    deadband = calibrated_deadband(config, model)
    comp = Compensation.from_config(config, model)
    braking = LimitParams.from_config(config, model)  # the rate limit, and the range less its margin
    rate_limit = braking.rate_limit
    if comp is None:
        # Without compensation the stage lifts its own pulses past the deadband to the floor the
        # compensation would use (the same calibration and margin).
        o = config.output
        floor = Compensation.from_calibration(deadband, o["compensation_margin"], o["engage_fraction"],
                                              o["release_fraction"]).floor
        min_rate, request_for = floor, None
    else:
        slope = (rate_limit - comp.floor) / rate_limit
        min_rate = comp.floor + comp.engage * slope  # the smallest rate the compensation sends on engaging

        def request_for(rates):
            """The request whose compensated output is `rates` (each 0 or ≥ min_rate)."""
            mag = np.maximum((np.abs(rates) - comp.floor) / slope, comp.engage)
            return np.where(rates != 0.0, np.sign(rates) * mag, 0.0)
    params = FinishParams(**{k: float(f[k]) for k in FinishParams.__dataclass_fields__})
    return Finisher(model, controller, params, dt=config.dt, lag_s=a["lag_s"], dead_time_s=a["dead_time_s"],
                    feedback_age_s=a["feedback_age_s"], deadband=deadband, min_rate=min_rate, request_for=request_for,
                    lower=braking.q_min, upper=braking.q_max, output_stage=(braking, comp),
                    accept_mm=(config.alignment["precision_collar_mm"], config.alignment["precision_toe_mm"]))
