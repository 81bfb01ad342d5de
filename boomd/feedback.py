"""The feedback checks: which joint feedback the daemon believes and which faults it finds
(SPEC §7). Pure like `boomd.limits`: no bus, no clock, no log. The daemon reads the bus and
stamps each frame in daemon time; these functions take the frame's E2E outcome, the decoded
reading or the cycle's time, and the joint's `JointTrack`, update the track and return verdicts
(the faults found, the drop to count). The daemon latches the faults into its state machine.

Faults found here (FaultCode, with the joint):
  FEEDBACK_SILENT       no frame at all from a joint for feedback.max_age_ms
  FEEDBACK_STALE        frames arrive, but none valid for max_age_ms
  FEEDBACK_BAD_CRC      max_bad_in_row frames in a row fail E2E (CRC, length), or
                        max_bad_in_window bad frames of any kind within bad_window_ms
                        (interleaved: a second sender, a flaky node)
  FEEDBACK_FROZEN_COUNTER  max_bad_in_row frames in a row repeat the alive counter
  FEEDBACK_COUNTER_SKIP max_bad_in_row frames in a row skip more than counter_max_delta
                        counts (such a frame is not used: lost frames, or a second sender)
  FEEDBACK_JUMP         a position jump or a speed no joint can make (jump_factor · a_max)
  FEEDBACK_OUT_OF_RANGE position outside the joint range ± range_margin
  STALE_POSITION        encoder unchanged for stale_position_ms while commanded to move
  MOTION_DISAGREES      over motion_window_ms the joint moved while commanded still, against
                        its command or faster than it, or did not move although commanded
                        steadily (≥ motion_min_fraction · a_max) one way, beyond what the
                        config's actuator: lag, dead time, feedback age, gain error and the
                        encoder's noise allow
  NODE_FAULT / NODE_COMM_LOST   the node says so (comm-lost: while enabled, after a grace)
Bad frames are dropped; `FrameVerdict.drop` names the counter (a key of the daemon's Stats.drops).
Every valid frame is checked, not only the newest of a cycle: a second sender on a joint's id
shows as counter skips or repeats, and as positions that jump between the two.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from boomd.can import CounterCheck, CounterMonitor, FaultCode, FeedbackFrame, NodeStatus


@dataclass(frozen=True)
class FeedbackParams:
    """The checks' thresholds from the config's `feedback` section, the model and the DBC.
    Per-joint values are tuples of plain floats: the per-frame checks run ~1000 times a second,
    where numpy scalars cost more."""

    max_age_s: float
    max_bad_in_row: int
    counter_max_delta: int
    jump_factor: float
    jump_counts: float
    stale_position_s: float
    stale_position_counts: int
    stale_rate_fraction: float
    comm_lost_grace_cycles: int
    bad_window_s: float
    max_bad_in_window: int
    motion_window_s: float
    motion_min_fraction: float
    # The actuator the motion check allows for (the config's `actuator:` section, boomd.actuator's names).
    lag_s: float
    dead_time_s: float
    feedback_age_s: float
    gain_error: float
    feedback_period_s: float  # the nodes' send period: the shortest time a jump is judged over
    range_lo: tuple[float, ...]  # joint range widened by range_margin (model units)
    range_hi: tuple[float, ...]
    a_max: tuple[float, ...]
    resolution: tuple[float, ...]  # one encoder count
    prismatic: tuple[bool, ...]
    joint_names: tuple[str, ...]

    @classmethod
    def from_config(cls, feedback: dict, model, codec, actuator: dict) -> "FeedbackParams":
        fb, act = feedback, actuator
        margin = np.where(model.prismatic, fb["range_margin_mm"], np.deg2rad(fb["range_margin_deg"]))
        return cls(
            max_age_s=fb["max_age_ms"] / 1000.0, max_bad_in_row=fb["max_bad_in_row"],
            counter_max_delta=fb["counter_max_delta"], jump_factor=fb["jump_factor"], jump_counts=fb["jump_counts"],
            stale_position_s=fb["stale_position_ms"] / 1000.0, stale_position_counts=fb["stale_position_counts"],
            stale_rate_fraction=fb["stale_rate_fraction"], comm_lost_grace_cycles=fb["comm_lost_grace_cycles"],
            bad_window_s=fb["bad_window_ms"] / 1000.0, max_bad_in_window=fb["max_bad_in_window"],
            motion_window_s=fb["motion_window_ms"] / 1000.0, motion_min_fraction=fb["motion_min_fraction"],
            lag_s=act["lag_s"], dead_time_s=act["dead_time_s"], feedback_age_s=act["feedback_age_s"],
            gain_error=act["gain_error"],
            feedback_period_s=(codec.feedback_msgs[0].cycle_time or 10) / 1000.0,
            range_lo=tuple(float(x) for x in model.q_min - margin),
            range_hi=tuple(float(x) for x in model.q_max + margin),
            a_max=tuple(float(x) for x in model.a_max),
            resolution=tuple(codec.resolution(j) for j in range(model.n_joints)),
            prismatic=tuple(bool(x) for x in model.prismatic), joint_names=tuple(model.joint_names))

    @property
    def n_joints(self) -> int:
        return len(self.a_max)

    def show(self, j: int, value: float) -> str:
        """A value of joint j for a message: mm, or deg for a revolute joint."""
        return f"{value:.2f} mm" if self.prismatic[j] else f"{math.degrees(value):.3f} deg"


@dataclass
class JointTrack:
    """What the daemon knows of one joint node."""

    counter: CounterMonitor
    seen: bool = False
    position: float = math.nan
    velocity: float = 0.0
    status: int = NodeStatus.OK
    position_raw: int | None = None
    decoded_t: float = -math.inf
    last_valid_t: float = -math.inf
    last_any_t: float = -math.inf
    last_change_t: float = -math.inf
    bad_in_row: int = 0
    moving_since: float | None = None  # daemon time since which it is commanded to move
    change_ref_raw: int | None = None  # the encoder reading the stale-position check compares against
    comm_lost_cycles: int = 0
    bad_times: deque = field(default_factory=deque)  # daemon times of the bad frames within bad_window_s
    readings: deque = field(default_factory=deque)  # (t, position) of the valid readings the motion check needs
    commands: deque = field(default_factory=deque)  # (t, rate sent, or None with enable off) from then on


class FeedbackFault(NamedTuple):
    """A fault found: the daemon latches it (`Daemon._fault(*fault)`); joint is 0-based."""

    code: FaultCode
    joint: int | None
    why: str


class FrameVerdict(NamedTuple):
    """One feedback frame's E2E verdict: `valid` frames are decoded and used; a frame that is not
    has `drop`, the counter to increment."""

    valid: bool
    drop: str | None
    fault: FeedbackFault | None


_VALID = FrameVerdict(True, None, None)
# Enum members looked up once (~0.15 µs a lookup on the class; the frame checks run ~800 times a second).
_NODE_FAULT, _COMM_LOST_STOP = NodeStatus.FAULT, NodeStatus.COMM_LOST_STOP
_REPEATED, _WRONG_SEQUENCE = CounterCheck.REPEATED, CounterCheck.WRONG_SEQUENCE
LAG_MEMORY = 5.0  # valve lag time constants a command is remembered for; what is older weighs e^-5 at most

# A bad frame's drop counter → the fault of max_bad_in_row of them in a row
_BAD = {"bad_crc": FaultCode.FEEDBACK_BAD_CRC, "bad_length": FaultCode.FEEDBACK_BAD_CRC,
        "counter_repeated": FaultCode.FEEDBACK_FROZEN_COUNTER, "counter_jump": FaultCode.FEEDBACK_COUNTER_SKIP}


def new_tracks(p: FeedbackParams) -> list[JointTrack]:
    return [JointTrack(CounterMonitor(p.counter_max_delta)) for _ in range(p.n_joints)]


def _bad(p: FeedbackParams, tr: JointTrack, joint: int, t: float, drop: str, what: str) -> FrameVerdict:
    """A frame not used: counted in a row and within the window; either count may fault."""
    tr.bad_in_row += 1
    times = tr.bad_times
    times.append(t)
    while times and times[0] <= t - p.bad_window_s:
        times.popleft()
    fault = None
    if tr.bad_in_row >= p.max_bad_in_row:
        fault = FeedbackFault(_BAD[drop], joint, f"{tr.bad_in_row} frames in a row {what}")
    elif len(times) >= p.max_bad_in_window:
        fault = FeedbackFault(FaultCode.FEEDBACK_BAD_CRC, joint, f"{len(times)} bad frames within "
                              f"{p.bad_window_s * 1000:.0f} ms (the last {what}), interleaved with valid ones")
    return FrameVerdict(False, drop, fault)


def check_frame(p: FeedbackParams, tr: JointTrack, joint: int, t: float, counter: int | None,
                e2e_error: str | None = None) -> FrameVerdict:
    """Every feedback frame, as it arrives at daemon time t: its alive counter, or the codec's
    reason for failing E2E (`E2EError.reason`). A frame that fails E2E, repeats the counter or
    skips more than counter_max_delta is not used; bad frames fault at max_bad_in_row in a row
    or max_bad_in_window within bad_window_s."""
    tr.last_any_t = t
    if e2e_error is not None:
        return _bad(p, tr, joint, t, "bad_length" if "length" in e2e_error else "bad_crc", f"failed E2E ({e2e_error})")
    last = tr.counter.last
    check = tr.counter.check(counter)
    if check is _REPEATED:
        return _bad(p, tr, joint, t, "counter_repeated", f"repeated the alive counter ({counter})")
    if check is _WRONG_SEQUENCE:
        return _bad(p, tr, joint, t, "counter_jump", f"skipped the alive counter ({last} -> {counter}, "
                    f"at most {p.counter_max_delta})")
    tr.bad_in_row = 0
    tr.last_valid_t = t
    return _VALID


def check_reading(p: FeedbackParams, tr: JointTrack, f: FeedbackFrame, t: float) -> list[FeedbackFault]:
    """Plausibility of a joint's newest valid frame of the cycle (decoded, stamped t): range
    (with margin), speed, jump since the last reading, the node's fault flag. The reading is
    taken into the track whatever the verdict."""
    j, position, velocity, status, _, position_raw = f
    faults = []
    lo, hi = p.range_lo[j], p.range_hi[j]
    if not lo <= position <= hi:
        faults.append(FeedbackFault(FaultCode.FEEDBACK_OUT_OF_RANGE, j, f"position {p.show(j, position)} outside "
                                    f"{p.show(j, lo)}…{p.show(j, hi)}"))
    if abs(velocity) > p.jump_factor * p.a_max[j]:
        faults.append(FeedbackFault(FaultCode.FEEDBACK_JUMP, j, f"velocity {p.show(j, velocity)}/s is implausible"))
    if tr.position_raw is not None:
        elapsed = max(t - tr.decoded_t, p.feedback_period_s)
        allowed = p.jump_factor * p.a_max[j] * elapsed + p.jump_counts * p.resolution[j]
        if abs(position - tr.position) > allowed:
            faults.append(FeedbackFault(FaultCode.FEEDBACK_JUMP, j, f"position jumped {p.show(j, position - tr.position)} "
                                        f"in {elapsed * 1000:.0f} ms (at most {p.show(j, allowed)})"))
    if status == _NODE_FAULT and tr.status != _NODE_FAULT:
        faults.append(FeedbackFault(FaultCode.NODE_FAULT, j, "the node reports a fault"))
    # "Unchanged" allows for encoder noise: the reading must leave a band of a few counts.
    ref = tr.change_ref_raw
    if ref is None or position_raw is None or abs(position_raw - ref) > p.stale_position_counts:
        tr.last_change_t = t
        tr.change_ref_raw = position_raw
    tr.position, tr.velocity, tr.status = position, velocity, status
    tr.position_raw, tr.decoded_t = position_raw, t
    tr.seen = True
    tr.readings.append((t, position))
    _trim(tr.readings, t - p.motion_window_s)
    return faults


def _memory_s(p: FeedbackParams) -> float:
    """How long before a motion window a rate can still act on it."""
    return p.feedback_age_s + p.dead_time_s + LAG_MEMORY * p.lag_s


def _trim(history: deque, start: float) -> None:
    """Drop what is older than the entry in effect at `start` (the newest one at or before it)."""
    while len(history) > 1 and history[1][0] <= start:
        history.popleft()


def check_cycle(p: FeedbackParams, tracks: list[JointTrack], now: float, *, started: bool, enabled: bool,
                enabled_cycles: int) -> list[FeedbackFault]:
    """Once a cycle, after the read: freshness, stale position, comm-lost. Before the daemon has
    `started` (STARTUP, WAITING) only a node's own fault flag counts; `enabled` is SEEKING or
    ALIGNED, for `enabled_cycles` cycles."""
    faults = []
    if not started:
        for j, tr in enumerate(tracks):
            if tr.status == NodeStatus.FAULT:
                faults.append(FeedbackFault(FaultCode.NODE_FAULT, j, "the node reports a fault"))
        return faults
    grace = p.comm_lost_grace_cycles
    for j, tr in enumerate(tracks):
        age = now - tr.last_valid_t
        if age > p.max_age_s:
            if now - tr.last_any_t > p.max_age_s:
                faults.append(FeedbackFault(FaultCode.FEEDBACK_SILENT, j, f"no frame for {age * 1000:.0f} ms"))
            else:
                faults.append(FeedbackFault(FaultCode.FEEDBACK_STALE, j, f"last valid frame {age * 1000:.0f} ms old"))
        if (tr.moving_since is not None and now - tr.moving_since >= p.stale_position_s
                and now - tr.last_change_t >= p.stale_position_s):
            faults.append(FeedbackFault(FaultCode.STALE_POSITION, j, f"encoder unchanged for "
                                        f"{(now - tr.last_change_t) * 1000:.0f} ms while commanded to move"))
        fault = check_motion(p, tr, j, now)
        if fault is not None:
            faults.append(fault)
        if enabled and tr.status == _COMM_LOST_STOP:
            tr.comm_lost_cycles += 1
            if enabled_cycles > grace and tr.comm_lost_cycles > grace:
                faults.append(FeedbackFault(FaultCode.NODE_COMM_LOST, j, "the node stopped: it reports comm-lost"))
        else:
            tr.comm_lost_cycles = 0
    return faults


def check_motion(p: FeedbackParams, tr: JointTrack, j: int, now: float) -> FeedbackFault | None:
    """Does the joint's motion over the last motion_window_s agree with the rates sent? Only
    where every rate that can still act on the window is known (enable on: with enable off the
    daemon does not know what moves the boom, e.g. the operator's levers).

    A first-order lag keeps the flow between the extremes of the set-points it was given, so
    over a window of w seconds the displacement lies within (1 ± gain_error) · the extreme rates
    sent from LAG_MEMORY lags before it (plus dead time and feedback age) on, times w +
    feedback_age, plus what older rates can still add (e^-LAG_MEMORY of them) and the encoder's
    noise at both ends (stale_position_counts each). Rates sent steadily one way at
    motion_min_fraction · a_max or more (above the valve deadband) must also move it at least
    (1 - gain_error) of that, less the same allowances."""
    readings, commands = tr.readings, tr.commands
    if len(readings) < 2 or not commands:
        return None
    t1, q1 = readings[-1]
    t0, q0 = readings[0]  # the newest reading at least one window older than t1 (`_trim`)
    w = t1 - t0
    if w < p.motion_window_s:
        return None
    memory_start = t0 - _memory_s(p)
    _trim(commands, memory_start)
    if commands[0][0] > memory_start:
        return None  # not enough history yet
    rates = [u for _, u in commands]
    if any(u is None for u in rates):
        return None
    a_max, g = p.a_max[j], p.gain_error
    older = math.exp(-LAG_MEMORY) * (1.0 + g) * a_max  # the most older rates can still add to the flow
    noise = 2.0 * p.stale_position_counts * p.resolution[j]
    span = w + p.feedback_age_s
    hi = (1.0 + g) * max(0.0, max(rates)) * span + older * p.lag_s + noise
    lo = -(1.0 + g) * max(0.0, -min(rates)) * span - older * p.lag_s - noise
    moved = q1 - q0

    def sent() -> str:  # formatted for a fault only, not for every joint every cycle
        return (f"{p.show(j, min(rates))}/s … {p.show(j, max(rates))}/s" if min(rates) != max(rates)
                else f"{p.show(j, rates[0])}/s")
    if not lo <= moved <= hi:
        return FeedbackFault(FaultCode.MOTION_DISAGREES, j, f"moved {p.show(j, moved)} in {w * 1000:.0f} ms while "
                             f"commanded {sent()} (at most {p.show(j, lo)} … {p.show(j, hi)})")
    slowest = min(abs(u) for u in rates)
    sign = 1.0 if rates[0] > 0 else -1.0
    if slowest >= p.motion_min_fraction * a_max and all(u * sign > 0 for u in rates):
        least = ((1.0 - g) * slowest - older) * (w - p.feedback_age_s) - noise
        if least > 0 and sign * moved < least:
            return FeedbackFault(FaultCode.MOTION_DISAGREES, j, f"moved {p.show(j, moved)} in {w * 1000:.0f} ms while "
                                 f"commanded {sent()} (at least {p.show(j, sign * least)}): stale or stuck")
    return None


def note_command(p: FeedbackParams, tracks: list[JointTrack], rates, enabled: bool, now: float) -> None:
    """The rates sent this cycle (what the motion check compares with); a joint commanded at
    stale_rate_fraction · a_max or more is moving from now on (what the stale-position check
    watches)."""
    frac = p.stale_rate_fraction
    for j, tr in enumerate(tracks):
        rate = float(rates[j]) if enabled else None
        if not tr.commands or tr.commands[-1][1] != rate:
            tr.commands.append((now, rate))
            _trim(tr.commands, now - p.motion_window_s - _memory_s(p))
        if enabled and abs(rates[j]) >= frac * p.a_max[j]:
            if tr.moving_since is None:
                tr.moving_since = now
        else:
            tr.moving_since = None


def all_fresh(p: FeedbackParams, tracks: list[JointTrack], now: float) -> bool:
    """A valid frame from every joint within max_age (WAITING may end)."""
    return all(now - tr.last_valid_t <= p.max_age_s for tr in tracks)


def healthy(p: FeedbackParams, tracks: list[JointTrack], now: float) -> tuple[bool, str]:
    """Every joint has fresh, valid, in-range feedback and no node reports a fault (a RESET may
    clear a latched state); else False and the first reason."""
    for j, tr in enumerate(tracks):
        name = f"joint {j + 1} ({p.joint_names[j]})"
        if not tr.seen or now - tr.last_valid_t > p.max_age_s:
            return False, f"{name}: no fresh valid feedback"
        if tr.bad_in_row:
            return False, f"{name}: its last frame was bad"
        recent_bad = sum(1 for t in tr.bad_times if t > now - p.bad_window_s)
        if recent_bad >= p.max_bad_in_window:
            return False, f"{name}: {recent_bad} bad frames within {p.bad_window_s * 1000:.0f} ms"
        if tr.status == NodeStatus.FAULT:
            return False, f"{name}: the node reports a fault"
        if not p.range_lo[j] <= tr.position <= p.range_hi[j]:
            return False, f"{name}: position out of range"
    return True, ""


def positions(tracks: list[JointTrack]) -> np.ndarray:
    return np.array([tr.position for tr in tracks])


def velocities(tracks: list[JointTrack]) -> np.ndarray:
    return np.array([tr.velocity for tr in tracks])
