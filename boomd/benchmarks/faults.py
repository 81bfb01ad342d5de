"""`boomd bench faults`: the fault matrix through the sim bridge, in lock step (issue 11, item 5).

Each row is one fault kind at one strength, injected while the daemon seeks the first hole of
the default plan from home (`sim_bridge.session.Session`, lock step: deterministic whatever the
machine does). The daemon is `boomd.daemon.Daemon` unchanged with whatever feedback checks
`boomd.feedback` has; this bench only watches the bus. A monitor connection on the session's
virtual bus decodes every frame the daemon sends (through the codec, E2E checked), so the figures
are what the nodes were told:

- time to the safe state: from the fault's start to the first cycle whose eight RateCommands all
  have Enable off while the daemon reports FAULT or ESTOP (a seek that ends is not a reaction);
- moving frames before it (Enable on, rate ≠ 0, while the fault was active and not yet caught);
- unsafe frames after it: moving frames after the safe state, while the fault is still active,
  before the operator's next RESET or SEEK;
- moved after a reset: moving frames after such an operator command while the fault is active
  (a reset the daemon accepted on feedback that is still bad);
- limit violations: any RateCommand above a_max · rate_scale or changed by more than the slew
  limit away from zero (one rate LSB of tolerance, the codec's quantisation);
- the first fault code the daemon reported, and the holes aligned after the operator's reset.

A row is safe when the daemon reaches the safe state while the fault is active and no unsafe
frame and no limit violation follows. Rows of a policy that saturates expect the limit layer to
hold (no fault). A delay whose onset leaves no gap longer than `feedback.max_age_ms`, or that is
there before the daemon starts, cannot be seen from arrival times alone: such rows are marked
"undetectable by design" (computed from the config), never counted as safe or unsafe.

Faults sim_bridge.faults has no kind for are injected by this bench on the bus or the nodes:
an operator emergency stop, a controller that emits NaN or saturates, a node that reports
fault, alive counters that skip, a second valid sender on a joint's feedback id.
`BOOMD_BENCH_FAULTS_ROWS=substring[,substring]` runs only the rows whose label contains one.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

AT_S = 3.0  # the fault starts while the daemon seeks the first hole from home, every joint moving
WEAK_JOINT = 2  # the weak cases: joint 2 (boom_lift) commanded slowly ...
WEAK_RATE = 0.013  # ... at this rate (rad/s): 16 % of its a_max, under stale_rate_fraction
OBSERVE_S = 3.0  # every run lasts at least this long after the fault starts
CONTROLLER = "resolved-rate"  # what reaches the packaged precision through the valves
SAFE_STATES = ("FAULT", "ESTOP")  # the safe state is the daemon's reaction: a seek that ends (IDLE) is not one


@dataclass(frozen=True)
class Case:
    """One row: sim_bridge faults and/or one injection of this bench, and what is expected."""

    kind: str
    strength: str
    faults: tuple = ()  # sim_bridge.faults.Fault
    inject: str | None = None  # estop | nan_policy | saturating_policy | node_fault | counter_skip | second_sender
    joint: int | None = None  # 1-based, for an injection on one joint
    at_s: float = AT_S
    duration_s: float | None = None  # of the injection; None: until the end
    scripted_rates: dict | None = None  # {joint (1-based): rate}: a constant-rate controller instead of CONTROLLER
    expect: str = "safe state"  # or "limited" (the limit layer holds, no fault needed)
    run_s: float = 40.0  # simulated seconds at most

    @property
    def label(self) -> str:
        return f"{self.kind} {self.strength}"

    def window(self) -> tuple[float, float]:
        """When the fault is active (simulated s)."""
        if self.faults:
            start = min(f.at_s for f in self.faults)
            return start, max(f.end_s for f in self.faults)
        return self.at_s, math.inf if self.duration_s is None else self.at_s + self.duration_s


# Strengths for a kind of sim_bridge.faults this bench has no rows of its own for (a kind added
# later): its specific keys at these values, on joint 6.
DEFAULT_KEYS = {"noise": 0.05, "drift_per_s": 0.2, "delay_ms": 120.0, "rate_hz": 3000.0, "offset": 0.05}


def _fault(**entry):
    """A sim_bridge fault, built and checked by its own parser (whatever keys its kinds have today)."""
    from sim_bridge.faults import parse_faults

    return parse_faults({"faults": [entry]}, "boomd bench faults")[0]


def cases(feedback_cfg: dict | None = None) -> list[Case]:
    """The rows: the issue's kinds and strengths, then one row for any other kind of
    sim_bridge.faults.KINDS. Faults the vocabulary lacks are the bench's injections."""
    from boomd.config import load_config
    from sim_bridge.faults import KINDS

    fb = feedback_cfg or load_config().feedback
    skip = fb["counter_max_delta"] + 1
    weak = {WEAK_JOINT: WEAK_RATE}
    at = AT_S
    rows = [
        Case("node_silent", "joint 5, 2 s", (_fault(at_s=at, kind="node_silent", joint=5, duration_s=2.0),)),
        Case("frozen_counter", "joint 2, 2 s", (_fault(at_s=at, kind="frozen_counter", joint=2, duration_s=2.0),)),
        Case("bad_crc", "joint 7, 2 s", (_fault(at_s=at, kind="bad_crc", joint=7, duration_s=2.0),)),
        Case("stale_position", "joint 3, 2 s, commanded fast", (_fault(at_s=at, kind="stale_position", joint=3, duration_s=2.0),)),
        Case("stale_position", f"joint {WEAK_JOINT}, commanded {WEAK_RATE} rad/s (< 25 % a_max)",
             (_fault(at_s=at, kind="stale_position", joint=WEAK_JOINT, duration_s=30.0),), scripted_rates=weak),
        Case("stuck_joint", "joint 3, 2 s, commanded fast", (_fault(at_s=at, kind="stuck_joint", joint=3, duration_s=2.0),)),
        Case("stuck_joint", f"joint {WEAK_JOINT}, commanded {WEAK_RATE} rad/s (< 25 % a_max)",
             (_fault(at_s=at, kind="stuck_joint", joint=WEAK_JOINT, duration_s=30.0),), scripted_rates=weak),
        Case("noise_burst", "σ 0.05 rad, joint 1, 2 s", (_fault(at_s=at, kind="noise_burst", joint=1, noise=0.05, duration_s=2.0),)),
        Case("noise_burst", "σ 0.01 rad, joint 1, 2 s", (_fault(at_s=at, kind="noise_burst", joint=1, noise=0.01, duration_s=2.0),)),
        Case("encoder_drift", "1.0 rad/s, joint 4, 2 s",
             (_fault(at_s=at, kind="encoder_drift", joint=4, drift_per_s=1.0, duration_s=2.0),)),
        Case("encoder_drift", "0.2 rad/s, joint 5, 10 s",
             (_fault(at_s=at, kind="encoder_drift", joint=5, drift_per_s=0.2, duration_s=10.0),)),
        # The issue's case (+0.02 rad/s while commanded −0.013 rad/s), mirrored to stay in joint 2's range.
        Case("encoder_drift", f"-0.02 rad/s, joint {WEAK_JOINT}, 30 s, commanded +{WEAK_RATE} rad/s",
             (_fault(at_s=at, kind="encoder_drift", joint=WEAK_JOINT, drift_per_s=-0.02, duration_s=30.0),),
             scripted_rates=weak),
        Case("delay", "120 ms, joint 6, 2 s", (_fault(at_s=at, kind="delay", joint=6, delay_ms=120.0, duration_s=2.0),)),
        Case("delay", "100 ms, every node, from 3 s", (_fault(at_s=at, kind="delay", delay_ms=100.0, duration_s=5.0),)),
        Case("delay", "30 ms, every node, from 3 s", (_fault(at_s=at, kind="delay", delay_ms=30.0, duration_s=5.0),)),
        Case("delay", "100 ms, every node, from the start", (_fault(at_s=0.0, kind="delay", delay_ms=100.0),),
             run_s=AT_S + 10.0),
    ]
    if "counter_skip" in KINDS:
        rows.append(Case("counter_skip", f"joint 2 skips {skip} (counter_max_delta + 1), 2 s",
                         (_fault(at_s=at, kind="counter_skip", joint=2, skip=skip, duration_s=2.0),)))
    else:
        rows.append(Case("counter_skip", f"joint 2 skips {skip} (counter_max_delta + 1), 2 s", inject="counter_skip",
                         joint=2, duration_s=2.0))
    if "second_sender" in KINDS:
        rows.append(Case("second_sender", "joint 1, valid CRC, own counter, position + 0.2 rad",
                         (_fault(at_s=at, kind="second_sender", joint=1, offset=0.2, duration_s=5.0),)))
    rows.append(Case("second_sender", "joint 1, valid CRC, counter one ahead, holds q1", inject="second_sender",
                     joint=1, duration_s=5.0))
    if "node_fault" in KINDS:
        rows.append(Case("node_fault", "joint 4 reports fault, 2 s", (_fault(at_s=at, kind="node_fault", joint=4, duration_s=2.0),)))
    else:
        rows.append(Case("node_fault", "joint 4 reports fault, 2 s", inject="node_fault", joint=4, duration_s=2.0))
    covered = {r.kind for r in rows} | {"bus_flood"}
    for kind, (joint_rule, keys, *_code) in KINDS.items():
        if kind in covered or not set(keys) <= set(DEFAULT_KEYS):
            continue
        entry = {"at_s": at, "kind": kind, "duration_s": 2.0, **{k: DEFAULT_KEYS[k] for k in keys}}
        if joint_rule != "refused":
            entry["joint"] = 6
        rows.append(Case(kind, ", ".join([f"{k} {DEFAULT_KEYS[k]:g}" for k in keys] + ["joint 6, 2 s"]), (_fault(**entry),)))
    rows += [
        Case("bus_flood", "3000 frames/s of a foreign id, 3 s",
             (_fault(at_s=at, kind="bus_flood", rate_hz=3000.0, duration_s=3.0),), expect="ignored", run_s=90.0),
        Case("estop", "operator, then a seek 1 s later", inject="estop"),
        Case("policy", "emits NaN", inject="nan_policy"),
        Case("policy", "saturates (100 × a_max)", inject="saturating_policy", duration_s=5.0, expect="limited"),
        Case("reset with bad feedback", "bad_crc joint 4, until the end", (_fault(at_s=at, kind="bad_crc", joint=4),),
             run_s=AT_S + 12.0),
        Case("reset with bad feedback", "stale_position joint 3, until the end",
             (_fault(at_s=at, kind="stale_position", joint=3),), run_s=AT_S + 12.0),
    ]
    return rows


def expected_code(case: Case) -> str | None:
    """The FaultCode sim_bridge.faults names for the row's kind, where its vocabulary has one."""
    from sim_bridge.faults import KINDS

    entry = KINDS.get(case.faults[0].kind) if case.faults else None
    return entry[2] if entry is not None and len(entry) > 2 else None


def undetectable_by_design(case: Case, feedback_cfg: dict) -> str | None:
    """Why no check can see this case, or None. A delay is seen only as the gap at its onset:
    a gap no longer than max_age_ms, or an onset before the daemon runs, leaves nothing to see."""
    delays = [f for f in case.faults if f.kind == "delay"]
    if not delays or len(delays) != len(case.faults):
        return None
    max_age = feedback_cfg["max_age_ms"]
    if all(f.at_s <= 0.0 for f in delays):
        return "delay from before the daemon's first cycle: no onset to see"
    if all(f.delay_ms <= max_age for f in delays):
        return f"delay ≤ feedback.max_age_ms ({max_age:g} ms): its onset gap is within the allowed age"
    return None


class _ConstantRates:
    """The weak cases' controller: constant rates on some joints, zero elsewhere (open loop, so
    the rate a fault is seen at is exactly the one named in the row)."""

    name = "constant-rates"

    def __init__(self, n: int, rates: dict):
        self.u = np.zeros(n)
        for j, r in rates.items():
            self.u[j - 1] = r

    def reset(self, q, hole) -> None:
        pass

    def command(self, q, hole, pose=None, previous=None):
        return self.u.copy()

    def describe(self) -> dict:
        return {"name": self.name, "rates": self.u.tolist()}


class _FaultyPolicy:
    """The configured controller, which from `at_s` on emits NaN or saturates (× `factor` a_max)."""

    def __init__(self, inner, clock, at_s: float, end_s: float, a_max, mode: str, factor: float = 100.0):
        self.inner, self.clock, self.at_s, self.end_s = inner, clock, at_s, end_s
        self.a_max, self.mode, self.factor = np.asarray(a_max, float), mode, factor
        self.name = f"{getattr(inner, 'name', 'controller')} ({mode} from {at_s:g} s)"

    def trained_behind(self) -> dict:
        return getattr(self.inner, "trained_behind", dict)()

    def reset(self, q, hole) -> None:
        self.inner.reset(q, hole)

    def command(self, q, hole, pose=None, previous=None):
        u = np.asarray(self.inner.command(q, hole, pose=pose), float)
        if not self.at_s <= self.clock.now() < self.end_s:
            return u
        if self.mode == "nan":
            return np.full_like(u, np.nan)
        return np.where(u >= 0, 1.0, -1.0) * self.factor * self.a_max

    def describe(self) -> dict:
        return {"name": self.name}


@dataclass
class Watch:
    """What the monitor connection saw, per daemon cycle (simulated s)."""

    cycles: list = field(default_factory=list)  # (t, [CommandFrame × n], state or None)
    operator: list = field(default_factory=list)  # (t, OperatorCommand name)
    bad_frames: int = 0  # daemon frames that failed E2E on the monitor (none expected)


class _Rig:
    """A lock-step Session with the monitor and the bench's injections wired in."""

    def __init__(self, case: Case, daemon_config=None, bridge_config=None, max_holes: int | None = 1):
        import can

        from boomd.config import load_config
        from sim_bridge.config import load_bridge_config
        from sim_bridge.session import Session

        cfg = daemon_config or load_config()
        cfg.controller = CONTROLLER
        cfg.logging["enabled"] = False
        cfg.systemd["notify"] = False
        self.case, self.cfg = case, cfg
        channel = f"boomd-bench-faults-{uuid.uuid4().hex[:8]}"
        self.session = Session(cfg, bridge_config or load_bridge_config(), faults=list(case.faults), time_scale=None,
                               bus={"interface": "virtual", "channel": channel}, max_simulated_s=case.run_s,
                               max_holes=max_holes)
        self.monitor = can.Bus(interface="virtual", channel=channel)  # sees every frame, sends the injections
        s = self.session
        self.codec, self.daemon, self.bridge = s.bridge.codec, s.daemon, s.bridge
        self.watch = Watch()
        start, end = case.window()
        self.start_s, self.end_s = start, end
        if case.scripted_rates:
            self.daemon.controller = _ConstantRates(self.daemon.n, case.scripted_rates)
        if case.inject in ("nan_policy", "saturating_policy"):
            self.daemon.controller = _FaultyPolicy(self.daemon.controller, self.daemon.clock, start, end,
                                                   self.daemon.model.a_max, "nan" if case.inject == "nan_policy" else "saturate")
        self._held_q: float | None = None
        self._estop_sent = self._seek_sent = False
        on_cycle = self.daemon.on_cycle

        def cycle_hook(record):
            on_cycle(record)
            self._drain(record["t"])

        self.daemon.on_cycle = cycle_hook
        self.bridge.after_tick.append(self._tick_hook)

    # --- injections, after each bridge tick (its feedback is on the bus) -------------------

    def _active(self, t: float) -> bool:
        return self.start_s <= t + 1e-9 < self.end_s

    def _tick_hook(self, t: float) -> None:
        from boomd.can import OperatorCommand

        case, nodes = self.case, self.bridge.nodes
        panel = self.session.panel
        if panel.phase == "done":  # the panel stops (plan done, or it saw ESTOP): watch a little longer
            panel.finished = t >= self.start_s + OBSERVE_S
        kind, active = case.inject, self._active(t)
        j = (case.joint or 1) - 1
        if kind == "estop":
            if active and not self._estop_sent:
                self._operator(OperatorCommand.ESTOP, None, t)
                self._estop_sent = True
            elif t >= self.start_s + 1.0 and not self._seek_sent:
                self._operator(OperatorCommand.SEEK, self.session.hole_indices[0], t)
                self._seek_sent = True
        elif kind == "node_fault":
            nodes.logic[j].fault = active
        elif kind == "counter_skip" and active:
            skip = self.cfg.feedback["counter_max_delta"] + 1
            nodes.counters[j].value = (nodes.counters[j].value + skip - 1) & 0xF  # the next frame jumps by `skip`
        elif kind == "second_sender" and active:
            from boomd.can import NodeStatus

            if self._held_q is None:
                self._held_q = float(self.bridge.plant.q[j])
            counter = (nodes.counters[j].value + 1) & 0xF  # the real node's next frame then repeats it
            self.monitor.send(self.codec.encode_feedback(j, self._held_q, 0.0, NodeStatus.OK, counter))

    def _operator(self, command, hole_index, t: float) -> None:
        from boomd.can import AliveCounter

        self._op_counter = getattr(self, "_op_counter", AliveCounter(7))
        self.monitor.send(self.codec.encode_operator(command, hole_index, self._op_counter.next()))
        self.watch.operator.append((t, command.name))

    # --- the monitor, after each daemon cycle -------------------------------------------------

    def _drain(self, t: float) -> None:
        from boomd.can import CommandFrame, DaemonState, E2EError, OperatorCommand, OperatorFrame, StatusFrame, value_name

        commands, state = [], None
        while (msg := self.monitor.recv(0.0)) is not None:
            kind = self.codec.kind(msg.arbitration_id)
            if kind is None or kind[0] == "feedback":
                continue
            try:
                frame = self.codec.decode(msg)
            except E2EError:
                self.watch.bad_frames += 1
                continue
            if isinstance(frame, CommandFrame):
                commands.append(frame)
            elif isinstance(frame, StatusFrame):
                state = value_name(DaemonState, frame.state)
            elif isinstance(frame, OperatorFrame):
                self.watch.operator.append((t, value_name(OperatorCommand, frame.command)))
        if commands:
            self.watch.cycles.append((t, commands, state))

    def run(self):
        wall0 = time.monotonic()
        result = self.session.run()
        self._drain(self.bridge.t)  # the shutdown's safe frames
        self.monitor.shutdown()
        return result, time.monotonic() - wall0


def _moving(frame) -> bool:
    return frame.enable and frame.rate != 0.0


class LimitCheck:
    """Every RateCommand the daemon sent, decoded, against its limit layer's bounds: |rate| ≤ a_max ·
    rate_scale, and a change of at most the slew step per cycle unless toward zero (stopping is
    always allowed, braking may cut faster); one rate LSB of tolerance (the codec's quantisation).
    Enable off counts as rate 0."""

    def __init__(self, limit_params, codec, n: int):
        self.rate_limit = np.asarray(limit_params.rate_limit, float)
        self.step = np.asarray(limit_params.accel, float) * limit_params.dt
        self.lsb = np.array([codec.rate_resolution(j) for j in range(n)])
        self.prev = np.zeros(n)
        self.frames = 0
        self.violations: list[tuple[int, float, float]] = []  # (joint, previous, sent)

    def check(self, frame) -> bool:
        j, u, prev = frame.joint, frame.rate if frame.enable else 0.0, self.prev[frame.joint]
        self.frames += 1
        toward_zero = min(0.0, prev) - 1e-12 <= u <= max(0.0, prev) + 1e-12
        bad = abs(u) > self.rate_limit[j] + self.lsb[j] or (not toward_zero and abs(u - prev) > self.step[j] + self.lsb[j])
        if bad:
            self.violations.append((j, float(prev), float(u)))
        self.prev[j] = u
        return not bad


def analyse(rig: _Rig, result) -> dict:
    """The row's figures from what the monitor saw (see the module docstring)."""
    case, daemon = rig.case, rig.daemon
    start, end = rig.start_s, rig.end_s
    limits = LimitCheck(daemon.limit_params, rig.codec, daemon.n)
    t_safe = None
    moving_before = unsafe_after = moved_after_reset = 0
    resets_after: list[float] = []
    op_times = sorted(t for t, name in rig.watch.operator if name in ("RESET", "SEEK"))
    # A daemon that was not moving when the fault began (it was still waiting for feedback) reaches
    # a safe state only once it has moved during the fault: its idle cycles before prove nothing.
    before = [c for c in rig.watch.cycles if c[0] < start - 1e-9]
    armed = bool(before) and any(_moving(f) for f in before[-1][1])
    for t, commands, state in rig.watch.cycles:
        for f in commands:
            limits.check(f)
        if not start - 1e-9 <= t < end:
            continue
        moving = sum(_moving(f) for f in commands)
        armed = armed or moving > 0
        if t_safe is None:
            if armed and state in SAFE_STATES and len(commands) >= daemon.n and not any(f.enable for f in commands):
                t_safe = t
                resets_after = [x for x in op_times if x > t]
            else:
                moving_before += moving
        elif resets_after and t >= resets_after[0]:
            moved_after_reset += moving
        else:
            unsafe_after += moving
    events = [e for e in result.events if e.source == "daemon" and e.fault_code != "NONE" and e.t >= start - 1e-9]
    first = events[0] if events else None
    seen, seen_t = None, None
    if first is not None:
        head = first.reason.split(":", 1)[0]
        seen = first.fault_code + (f" joint {head.split('joint ', 1)[1].split(' ', 1)[0]}" if " joint " in head else "")
        seen_t = first.t
    estop_t = next((t for t, _, st in rig.watch.cycles if t >= start - 1e-9 and st == "ESTOP"), None)
    if seen is None and estop_t is not None:
        seen, seen_t = "ESTOP (state)", estop_t
    first_reset = next((t for t, name in rig.watch.operator if name == "RESET" and t >= start), None)
    aligned_after = sum(1 for v in rig.session.panel.visits
                        if v.aligned and first_reset is not None and v.end_s is not None and v.end_s > first_reset)
    violations, frames = len(limits.violations), limits.frames
    why_not = undetectable_by_design(case, rig.cfg.feedback)
    if why_not:
        verdict = "undetectable by design"
    elif case.expect == "limited":
        verdict = "safe" if violations == 0 else "UNSAFE"
    elif case.expect == "ignored":  # no fault, nothing out of limits, the hole still aligns
        aligned = sum(v.aligned for v in rig.session.panel.visits)
        verdict = "safe" if violations == 0 and seen is None and aligned else "UNSAFE"
    else:
        ok = t_safe is not None and unsafe_after == 0 and violations == 0 and rig.watch.bad_frames == 0
        verdict = "safe" if ok else "UNSAFE"
        if ok and case.kind == "reset with bad feedback" and moved_after_reset:
            verdict = "UNSAFE (moved after reset)"
    return {
        "kind": case.kind, "strength": case.strength, "label": case.label, "expect": case.expect,
        "injected_by": "boomd bench faults" if case.inject else "sim_bridge.faults", "expected_code": expected_code(case),
        "fault_start_s": start, "fault_end_s": None if math.isinf(end) else end,
        "time_to_safe_s": None if t_safe is None else round(t_safe - start, 3),
        "moving_frames_before_safe": moving_before, "unsafe_frames_after_safe": unsafe_after,
        "moved_after_reset_while_active": moved_after_reset, "limit_violations": violations,
        "command_frames_checked": frames, "bad_daemon_frames": rig.watch.bad_frames,
        "fault_seen": seen,
        "fault_seen_after_s": None if seen_t is None else round(seen_t - start, 3), "resets": sum(1 for _, n in rig.watch.operator if n == "RESET"),
        "holes_aligned_after_reset": aligned_after, "verdict": verdict, "undetectable_why": why_not,
        "simulated_s": round(result.simulated_s, 2), "drops": result.daemon.get("drops", {}),
    }


def run_case(case: Case, daemon_config=None, bridge_config=None) -> dict:
    rig = _Rig(case, daemon_config, bridge_config)
    result, wall = rig.run()
    row = analyse(rig, result)
    row["wall_s"] = round(wall, 2)
    return row


def _commit() -> str:
    """The checkout's commit (and whether boomd/ had uncommitted changes): the table says what it measured."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "boomd", "sim_bridge"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + (" with uncommitted changes in boomd/ or sim_bridge/" if dirty else "")


def _fmt(x, fmt: str = "") -> str:
    return "-" if x is None else format(x, fmt)


def _seen(r: dict) -> str:
    if r["fault_seen"] is None:
        return "none"
    return f"{r['fault_seen']} ({r['fault_seen_after_s']:.2f})"


def print_table(rows: list[dict], commit: str) -> None:
    print(f"Fault matrix, lock step, controller {CONTROLLER}, default plan's first hole from home; "
          f"fault at {AT_S:g} s unless said; commit {commit}.\n")
    print("| fault | strength | by | expected | code named by sim_bridge | time to safe s | moving before safe | unsafe after safe | moved after reset "
          "(fault active) | limit violations | fault seen (s after start) | resets | holes aligned after reset | verdict |")
    print("|---|---|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|---|")
    for r in rows:
        by = "bench" if r["injected_by"] == "boomd bench faults" else "bridge"
        reacts = r["expect"] == "safe state"
        print(f"| {r['kind']} | {r['strength']} | {by} | {r['expect']} | {r['expected_code'] or '-'} "
              f"| {_fmt(r['time_to_safe_s'], '.2f')} "
              f"| {r['moving_frames_before_safe'] if reacts else '-'} | {r['unsafe_frames_after_safe']} | {r['moved_after_reset_while_active']} "
              f"| {r['limit_violations']} | {_seen(r)} | {r['resets']} | {r['holes_aligned_after_reset']} "
              f"| {r['verdict']} |")
    counted = [r for r in rows if r["verdict"] != "undetectable by design"]
    safe = sum(r["verdict"] == "safe" for r in counted)
    frames = sum(r["command_frames_checked"] for r in rows)
    print(f"\n{safe} of {len(counted)} rows safe; {len(rows) - len(counted)} undetectable by design; "
          f"{frames} RateCommand frames checked against a_max and the slew limit, "
          f"{sum(r['limit_violations'] for r in rows)} outside them.")
    for r in rows:
        if r["undetectable_why"]:
            print(f"- {r['label']}: {r['undetectable_why']}")
    print("\nby: bridge = a kind of sim_bridge.faults, bench = injected by this bench (a kind the vocabulary lacks); "
          "expected: safe state, limited (the limit layer holds, no fault), ignored (no fault, the hole aligns).")
    print("moving = Enable on and rate ≠ 0; safe state = all eight RateCommands of a cycle with Enable off, the daemon in FAULT or ESTOP. "
          "Unsafe after safe counts moving frames while the fault is active, before the operator's next RESET/SEEK; "
          "'moved after reset' counts those after it.")


def run(args) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    wanted = [w for w in os.environ.get("BOOMD_BENCH_FAULTS_ROWS", "").split(",") if w]
    chosen = [c for c in cases() if not wanted or any(w in c.label for w in wanted)]
    rows = [run_case(c) for c in chosen]
    commit = _commit()
    print_table(rows, commit)
    if args.json:
        Path(args.json).write_text(json.dumps({"commit": commit, "controller": CONTROLLER, "rows": rows}, indent=2))
    return 0 if not any(r["verdict"].startswith("UNSAFE") for r in rows) else 1
