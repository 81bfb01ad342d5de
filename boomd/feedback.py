"""The feedback checks: which joint feedback the daemon believes and which faults it finds
(SPEC §7). Pure like `boomd.limits`: no bus, no clock, no log. The daemon reads the bus and
stamps each frame in daemon time; these functions take the frame's E2E outcome, the decoded
reading or the cycle's time, and the joint's `JointTrack`, update the track and return verdicts
(the faults found, the drop to count). The daemon latches the faults into its state machine.

Faults found here (FaultCode, with the joint):
  FEEDBACK_SILENT       no frame at all from a joint for feedback.max_age_ms
  FEEDBACK_STALE        frames arrive, but none valid for max_age_ms
  FEEDBACK_BAD_CRC      max_bad_in_row frames in a row fail E2E (CRC, length)
  FEEDBACK_FROZEN_COUNTER  max_bad_in_row frames in a row repeat the alive counter
  FEEDBACK_JUMP         a position jump or a speed no joint can make (jump_factor · a_max)
  FEEDBACK_OUT_OF_RANGE position outside the joint range ± range_margin
  STALE_POSITION        encoder unchanged for stale_position_ms while commanded to move
  NODE_FAULT / NODE_COMM_LOST   the node says so (comm-lost: while enabled, after a grace)
Bad frames are dropped; `FrameVerdict.drop` names the counter (a key of the daemon's Stats.drops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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
    feedback_period_s: float  # the nodes' send period: the shortest time a jump is judged over
    range_lo: tuple[float, ...]  # joint range widened by range_margin (model units)
    range_hi: tuple[float, ...]
    a_max: tuple[float, ...]
    resolution: tuple[float, ...]  # one encoder count
    prismatic: tuple[bool, ...]
    joint_names: tuple[str, ...]

    @classmethod
    def from_config(cls, feedback: dict, model, codec) -> "FeedbackParams":
        fb = feedback
        margin = np.where(model.prismatic, fb["range_margin_mm"], np.deg2rad(fb["range_margin_deg"]))
        return cls(
            max_age_s=fb["max_age_ms"] / 1000.0, max_bad_in_row=fb["max_bad_in_row"],
            counter_max_delta=fb["counter_max_delta"], jump_factor=fb["jump_factor"], jump_counts=fb["jump_counts"],
            stale_position_s=fb["stale_position_ms"] / 1000.0, stale_position_counts=fb["stale_position_counts"],
            stale_rate_fraction=fb["stale_rate_fraction"], comm_lost_grace_cycles=fb["comm_lost_grace_cycles"],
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


class FeedbackFault(NamedTuple):
    """A fault found: the daemon latches it (`Daemon._fault(*fault)`); joint is 0-based."""

    code: FaultCode
    joint: int | None
    why: str


class FrameVerdict(NamedTuple):
    """One feedback frame's E2E verdict: `valid` frames may be decoded; `drop` names the counter
    to increment (a lost-frames counter jump is counted, yet the frame is valid)."""

    valid: bool
    drop: str | None
    fault: FeedbackFault | None


_VALID = FrameVerdict(True, None, None)
_VALID_AFTER_LOSS = FrameVerdict(True, "counter_jump", None)


def new_tracks(p: FeedbackParams) -> list[JointTrack]:
    return [JointTrack(CounterMonitor(p.counter_max_delta)) for _ in range(p.n_joints)]


def check_frame(p: FeedbackParams, tr: JointTrack, joint: int, t: float, counter: int | None,
                e2e_error: str | None = None) -> FrameVerdict:
    """Every feedback frame, as it arrives at daemon time t: its alive counter, or the codec's
    reason for failing E2E (`E2EError.reason`). Bad frames in a row fault at max_bad_in_row."""
    tr.last_any_t = t
    if e2e_error is not None:
        tr.bad_in_row += 1
        fault = None
        if tr.bad_in_row >= p.max_bad_in_row:
            fault = FeedbackFault(FaultCode.FEEDBACK_BAD_CRC, joint,
                                  f"{tr.bad_in_row} frames in a row failed E2E ({e2e_error})")
        return FrameVerdict(False, "bad_length" if "length" in e2e_error else "bad_crc", fault)
    check = tr.counter.check(counter)
    if check == CounterCheck.REPEATED:
        tr.bad_in_row += 1
        fault = None
        if tr.bad_in_row >= p.max_bad_in_row:
            fault = FeedbackFault(FaultCode.FEEDBACK_FROZEN_COUNTER, joint,
                                  f"alive counter stuck at {counter} for {tr.bad_in_row} frames")
        return FrameVerdict(False, "counter_repeated", fault)
    tr.bad_in_row = 0
    tr.last_valid_t = t
    return _VALID_AFTER_LOSS if check == CounterCheck.WRONG_SEQUENCE else _VALID


def check_reading(p: FeedbackParams, tr: JointTrack, f: FeedbackFrame, t: float) -> list[FeedbackFault]:
    """Plausibility of a joint's newest valid frame of the cycle (decoded, stamped t): range
    (with margin), speed, jump since the last reading, the node's fault flag. The reading is
    taken into the track whatever the verdict."""
    j = f.joint
    faults = []
    lo, hi = p.range_lo[j], p.range_hi[j]
    if not lo <= f.position <= hi:
        faults.append(FeedbackFault(FaultCode.FEEDBACK_OUT_OF_RANGE, j, f"position {p.show(j, f.position)} outside "
                                    f"{p.show(j, lo)}…{p.show(j, hi)}"))
    if abs(f.velocity) > p.jump_factor * p.a_max[j]:
        faults.append(FeedbackFault(FaultCode.FEEDBACK_JUMP, j, f"velocity {p.show(j, f.velocity)}/s is implausible"))
    if tr.position_raw is not None:
        elapsed = max(t - tr.decoded_t, p.feedback_period_s)
        allowed = p.jump_factor * p.a_max[j] * elapsed + p.jump_counts * p.resolution[j]
        if abs(f.position - tr.position) > allowed:
            faults.append(FeedbackFault(FaultCode.FEEDBACK_JUMP, j, f"position jumped {p.show(j, f.position - tr.position)} "
                                        f"in {elapsed * 1000:.0f} ms (at most {p.show(j, allowed)})"))
    if f.status == NodeStatus.FAULT and tr.status != NodeStatus.FAULT:
        faults.append(FeedbackFault(FaultCode.NODE_FAULT, j, "the node reports a fault"))
    # "Unchanged" allows for encoder noise: the reading must leave a band of a few counts.
    if tr.change_ref_raw is None or f.position_raw is None or abs(f.position_raw - tr.change_ref_raw) > p.stale_position_counts:
        tr.last_change_t = t
        tr.change_ref_raw = f.position_raw
    tr.position, tr.velocity, tr.status = f.position, f.velocity, f.status
    tr.position_raw, tr.decoded_t = f.position_raw, t
    tr.seen = True
    return faults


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
        if enabled and tr.status == NodeStatus.COMM_LOST_STOP:
            tr.comm_lost_cycles += 1
            if enabled_cycles > grace and tr.comm_lost_cycles > grace:
                faults.append(FeedbackFault(FaultCode.NODE_COMM_LOST, j, "the node stopped: it reports comm-lost"))
        else:
            tr.comm_lost_cycles = 0
    return faults


def note_command(p: FeedbackParams, tracks: list[JointTrack], rates, enabled: bool, now: float) -> None:
    """The rates sent this cycle: a joint commanded at stale_rate_fraction · a_max or more is
    moving from now on (what the stale-position check watches)."""
    frac = p.stale_rate_fraction
    for j, tr in enumerate(tracks):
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
        if tr.status == NodeStatus.FAULT:
            return False, f"{name}: the node reports a fault"
        if not p.range_lo[j] <= tr.position <= p.range_hi[j]:
            return False, f"{name}: position out of range"
    return True, ""


def positions(tracks: list[JointTrack]) -> np.ndarray:
    return np.array([tr.position for tr in tracks])


def velocities(tracks: list[JointTrack]) -> np.ndarray:
    return np.array([tr.velocity for tr in tracks])
