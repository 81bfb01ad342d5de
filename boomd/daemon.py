"""The boomd daemon: the SPEC §7 state machine on a 10 Hz absolute-deadline schedule.

Each cycle is read → update → write, as in ros2_control:
  read    drain the bus; every feedback frame is E2E-checked (CRC, alive counter), range- and
          jump-checked, and time-stamped in daemon time; operator commands are queued;
  update  feedback freshness and node status are checked, operator commands applied, the
          controller asked (SEEKING only) and its request passed through the limit layer,
          which alone decides what is sent;
  write   eight rate commands (zero with enable off unless SEEKING/ALIGNED), the status
          heartbeat, the error frame; then the cycle is logged and systemd notified.

States: STARTUP → WAITING (until valid feedback from all joints) → IDLE ⇄ SEEKING → ALIGNED
(within tolerance and settled for hold_cycles) → IDLE (stop) or SEEKING (next seek, or the boom
drifted out of tolerance); FAULT (latched until RESET with healthy feedback);
ESTOP (latched until RESET with healthy feedback); SHUTDOWN on SIGTERM/SIGINT.

Faults (FaultCode, reported in BoomdStatus with the joint), each latching FAULT at once:
  FEEDBACK_SILENT       no frame at all from a joint for feedback.max_age_ms
  FEEDBACK_STALE        frames arrive, but none valid for max_age_ms
  FEEDBACK_BAD_CRC      max_bad_in_row frames in a row fail E2E (CRC, length)
  FEEDBACK_FROZEN_COUNTER  max_bad_in_row frames in a row repeat the alive counter
  FEEDBACK_JUMP         a position jump or a speed no joint can make (jump_factor · a_max)
  FEEDBACK_OUT_OF_RANGE position outside the joint range ± range_margin
  STALE_POSITION        encoder unchanged for stale_position_ms while commanded to move
  NODE_FAULT / NODE_COMM_LOST   the node says so (comm-lost: while enabled, after a grace)
  CONTROLLER_NONFINITE / CONTROLLER_ERROR   the limit layer got NaN/inf, or the controller raised
  BUS_ERROR / LOG_ERROR bus-off error frame or sends failing / the log cannot be written
Bad frames are dropped and counted (Stats.drops, logged every cycle).

Time is daemon time from `boomd.clock` (a scaled monotonic clock; tests use a manual one).
"""

from __future__ import annotations

import gc
import json
import math
import os
import platform
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from boomd import __version__
from boomd.can import (AliveCounter, Codec, CounterCheck, CounterMonitor, DaemonState, E2EError, FaultCode,
                       FeedbackFrame, NodeStatus, OperatorCommand, OperatorFrame, open_bus)
from boomd.clock import ScaledClock, collector_in_slack
from boomd.config import Config, Resolved, resolve
from boomd.errors import BoomdError
from boomd.kinematics import forward
from boomd.limits import LimitParams, enforce
from boomd.notify import Notifier
from boomd.task import hole_errors

S = DaemonState
ENABLED_STATES = (S.SEEKING, S.ALIGNED)
LATCHED = (S.FAULT, S.ESTOP, S.SHUTDOWN)
CAN_ERR_BUSOFF = 0x40
MAX_FRAMES_PER_CYCLE = 2000  # a flood cannot hold the cycle in its read phase; the rest waits
FULL_COLLECTION_WALL_S = 0.03  # wall-clock slack a full garbage collection waits for
SCENE_EVERY = 5  # cycles between foxglove.SceneUpdate messages (and whenever the target changes)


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


@dataclass
class Stats:
    cycles: int = 0
    overruns: int = 0
    good_cycles: int = 0
    drops: dict = field(default_factory=lambda: {"bad_crc": 0, "bad_length": 0, "counter_repeated": 0,
                                                   "counter_jump": 0, "operator_bad": 0, "error_frames": 0,
                                                   "send_errors": 0, "rx_backlog": 0})


class Daemon:
    def __init__(self, config: Config, resolved: Resolved | None = None, *, bus: can.BusABC | None = None,
                 clock=None, notifier: Notifier | None = None, log_dir: str | Path | None = None,
                 enable_log: bool | None = None):
        self.cfg = config
        r = resolved or resolve(config)
        self.model, self.plan, self.controller = r.model, r.plan, r.controller
        self.codec = Codec(model=self.model)
        self.clock = clock or ScaledClock(config.timing["time_scale"])
        self.dt = config.dt
        lim, fb = config.limits, config.feedback
        margin = np.where(self.model.prismatic, lim["position_margin_mm"], np.deg2rad(lim["position_margin_deg"]))
        self.limit_params = LimitParams.from_model(
            self.model, self.dt, rate_scale=lim["rate_scale"], ramp_time_s=lim["ramp_time_s"],
            valve_lag_s=lim["valve_lag_s"], dead_time_s=lim["dead_time_s"], gain_margin=lim["gain_margin"],
            margin=margin)
        self.range_margin = np.where(self.model.prismatic, fb["range_margin_mm"], np.deg2rad(fb["range_margin_deg"]))
        self.feedback_period_s = (self.codec.feedback_msgs[0].cycle_time or 10) / 1000.0
        # Plain floats for the per-frame checks (numpy scalars cost more there).
        self._range_lo = [float(x) for x in self.model.q_min - self.range_margin]
        self._range_hi = [float(x) for x in self.model.q_max + self.range_margin]
        self._a_max = [float(x) for x in self.model.a_max]
        self._resolution = [self.codec.resolution(j) for j in range(self.model.n_joints)]
        self._cycle_faults: list[str] = []
        self.max_age = fb["max_age_ms"] / 1000.0
        self.stale_s = fb["stale_position_ms"] / 1000.0
        self.stale_counts = fb["stale_position_counts"]
        self.n = self.model.n_joints
        self.tracks = [JointTrack(CounterMonitor(fb["counter_max_delta"])) for _ in range(self.n)]
        self.cmd_counters = [AliveCounter() for _ in range(self.n)]
        self.status_counter = AliveCounter()
        self.errors_counter = AliveCounter()
        self.state = S.STARTUP
        self.fault_code = FaultCode.NONE
        self.fault_joint = 0
        self.fault_reason = ""
        self.hole_index: int | None = None
        self.step_count = 0
        self.aligned_count = 0
        self.enabled_cycles = 0
        self.u_prev = np.zeros(self.n)
        self.stats = Stats()
        self.bus = bus
        self._own_bus = bus is None
        self.notifier = notifier if notifier is not None else Notifier(enabled=config.systemd["notify"])
        self.enable_log = config.logging["enabled"] if enable_log is None else enable_log
        self.log_dir = Path(log_dir) if log_dir is not None else Path(config.logging["dir"])
        self.log = None
        self._stop = threading.Event()
        self._last_operator: tuple | None = None
        self._last_operator_t = -math.inf
        self._events: list[tuple[int, str]] = []
        self._last_status_text = ""
        self._status_sent_t = -math.inf
        self.last_record: dict = {}
        self.t_prev_cycle = -math.inf
        self.on_cycle = None  # test hook: called with each cycle record
        self._scene_hole: int | None = -1

    # --- setup and teardown -----------------------------------------------------------

    def open(self) -> None:
        """Open the bus and the log, tell systemd READY, enter WAITING."""
        if self.bus is None:
            self.bus = open_bus(self.cfg.bus, self.codec.can_filters())
        if self.enable_log:
            from boomd.mcaplog import McapLog

            lg = self.cfg.logging
            try:
                self.log = McapLog(self.log_dir, self.log_metadata(), rotate_bytes=lg["rotate_mb"] * 1e6,
                                   rotate_s=lg["rotate_s"] / self.clock.scale, chunk_size=lg["chunk_kb"] * 1024,
                                   flush_interval_s=lg["flush_interval_s"] / self.clock.scale)
            except OSError as exc:
                if self._own_bus:
                    self.bus.shutdown()
                raise BoomdError(f"logging.dir {self.log_dir}: cannot write the log: {exc.strerror or exc}") from None
        self._set_state(S.WAITING, "bus open")
        watchdog = self.notifier.watchdog_interval_s()
        if watchdog is not None and watchdog < 3 * self.dt / self.clock.scale:
            self._event(3, f"systemd WatchdogSec {watchdog:g} s is under three cycles: expect restarts")
            print(f"boomd: warning: WatchdogSec {watchdog:g} s is under three cycles", file=sys.stderr)
        self.notifier.ready(self.status_text())

    def log_metadata(self) -> dict[str, dict[str, str]]:
        model_src = Path(self.model.source) if self.model.source else None
        meta = {
            "config": {"source": self.cfg.source, "yaml": self.cfg.to_yaml()},
            "boom_model": {"name": self.model.name, "fingerprint": self.model.fingerprint, "source": self.model.source,
                           "yaml": model_src.read_text() if model_src and model_src.is_file() else ""},
            "plan": {"name": self.plan.name, "source": self.plan.source, "holes": str(len(self.plan))},
            "controller": {k: json.dumps(v) if not isinstance(v, str) else v
                           for k, v in self.controller.describe().items()},
            "dbc": {"path": str(self.codec.dbc_path), "sha256": self.codec.dbc_sha256},
            "software": {"boomd": __version__, "python": platform.python_version(), "python-can": can.__version__,
                         "numpy": np.__version__, "platform": platform.platform()},
            "timing": {"rate_hz": str(self.cfg.timing["rate_hz"]), "time_scale": str(self.clock.scale)},
        }
        if self.cfg.controller.startswith("policy:"):
            policy = getattr(self.controller, "policy", None)
            if policy is not None:
                meta["policy"] = {"path": str(getattr(policy, "path", "")), "sha256": str(getattr(policy, "sha256", "")),
                                  "weights_sha256": str(getattr(policy, "weights_sha256", "")),
                                  "metadata": json.dumps(getattr(policy, "metadata", {}), default=str)}
        return meta

    def shutdown(self, reason: str = "shutdown") -> None:
        """Send zero rates with enable off, the SHUTDOWN status, close the log, release the bus."""
        prev = self.state
        self.state = S.SHUTDOWN
        sent = []
        if self.bus is not None:
            for j in range(self.n):
                sent.append(self._send(self.codec.encode_command(j, 0.0, False, self.cmd_counters[j].next())))
            sent.append(self._send(self._status_frame()))
        self.u_prev[:] = 0.0
        self.notifier.stopping(f"SHUTDOWN ({reason})")
        if self.log is not None:
            t = self.clock.now()
            ns = self.clock.wall_ns(t)
            self.log.write("/can/tx", ns, _frames(sent, t, self.stats.cycles))
            self.log.event(ns, 2, f"{prev.name} -> SHUTDOWN: {reason}; zero rates with enable off sent")
            self.log.close()
        if self.bus is not None and self._own_bus:
            self.bus.shutdown()
        self.notifier.close()

    def request_stop(self, *_args) -> None:
        self._stop.set()

    # --- state ------------------------------------------------------------------------

    def _event(self, level: int, text: str) -> None:
        self._events.append((level, text))

    def _set_state(self, new: DaemonState, why: str) -> None:
        if new != self.state:
            self._event(2 if new not in (S.FAULT, S.ESTOP) else 4, f"{self.state.name} -> {new.name}: {why}")
            self.state = new

    def _fault(self, code: FaultCode, joint: int | None, why: str) -> None:
        """Latch FAULT (the first cause is kept); ESTOP and SHUTDOWN stay as they are."""
        where = f" joint {joint + 1} ({self.model.joint_names[joint]})" if joint is not None else ""
        self._cycle_faults.append(f"{code.name}{where}: {why}")
        if self.state in LATCHED:
            return
        self.fault_code = code
        self.fault_joint = 0 if joint is None else joint + 1
        self.fault_reason = f"{code.name}{where}: {why}"
        self._set_state(S.FAULT, self.fault_reason)

    def status_text(self) -> str:
        hole = ""
        if self.hole_index is not None:
            hole = f" hole {self.hole_index} ({self.plan.holes[self.hole_index].id})"
        fault = f" fault {self.fault_reason}" if self.state == S.FAULT else ""
        return f"{self.state.name}{hole}{fault}"

    # --- read ---------------------------------------------------------------------------

    def _read(self, now: float) -> tuple[dict, list[OperatorFrame]]:
        """Drain the bus. Every feedback frame is E2E-checked (CRC, alive counter); the newest
        valid frame of each joint is then decoded and checked for plausibility."""
        rx_t: list[int] = []
        rx_id: list[int] = []
        rx_data: list[str] = []
        operator = []
        newest: dict[int, tuple[can.Message, float]] = {}
        log_raw = self.log is not None and self.cfg.logging["raw_frames"]
        floor_t = self.t_prev_cycle if self.t_prev_cycle > -math.inf else now - self.dt
        fb = self.cfg.feedback
        max_bad = fb["max_bad_in_row"]
        kinds = self.codec._kind
        for _ in range(MAX_FRAMES_PER_CYCLE):
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as exc:
                self._fault(FaultCode.BUS_ERROR, None, f"receive failed: {exc}")
                break
            if msg is None:
                break
            arrival = self.clock.from_wall(msg.timestamp)
            t = now if arrival is None else min(max(arrival, floor_t), now)
            if log_raw:
                rx_t.append(int(t * 1e6))
                rx_id.append(msg.arbitration_id)
                rx_data.append(msg.data.hex())
            if msg.is_error_frame:
                self.stats.drops["error_frames"] += 1
                if msg.arbitration_id & CAN_ERR_BUSOFF:
                    self._fault(FaultCode.BUS_ERROR, None, "bus-off")
                continue
            if msg.is_extended_id or msg.is_remote_frame:
                continue
            kind = kinds.get(msg.arbitration_id)
            if kind is None:
                continue
            name, j = kind
            if name == "feedback":
                tr = self.tracks[j]
                tr.last_any_t = t
                try:
                    counter = self.codec.check_e2e(msg.arbitration_id, msg.data)
                except E2EError as exc:
                    self.stats.drops["bad_length" if "length" in exc.reason else "bad_crc"] += 1
                    tr.bad_in_row += 1
                    if tr.bad_in_row >= max_bad:
                        self._fault(FaultCode.FEEDBACK_BAD_CRC, j, f"{tr.bad_in_row} frames in a row failed E2E ({exc.reason})")
                    continue
                check = tr.counter.check(counter)
                if check == CounterCheck.REPEATED:
                    self.stats.drops["counter_repeated"] += 1
                    tr.bad_in_row += 1
                    if tr.bad_in_row >= max_bad:
                        self._fault(FaultCode.FEEDBACK_FROZEN_COUNTER, j,
                                    f"alive counter stuck at {counter} for {tr.bad_in_row} frames")
                    continue
                if check == CounterCheck.WRONG_SEQUENCE:
                    self.stats.drops["counter_jump"] += 1  # frames were lost; this one is still valid
                tr.bad_in_row = 0
                tr.last_valid_t = t
                newest[j] = (msg, t)
            elif name == "operator":
                try:
                    operator.append(self.codec.decode(msg))
                except E2EError as exc:
                    self.stats.drops["operator_bad"] += 1
                    self._event(3, f"operator frame dropped: {exc}")
        else:
            self.stats.drops["rx_backlog"] += 1  # the cap was hit: frames left for the next cycle
        for j, (msg, t) in newest.items():
            self._feedback(j, self.codec.decode(msg, check=False), t)
        rx_log = {"t_us": rx_t, "id": rx_id, "dlc": [len(d) // 2 for d in rx_data], "data": rx_data}
        return rx_log, operator

    def _feedback(self, j: int, f: FeedbackFrame, t: float) -> None:
        """Plausibility of a joint's newest valid frame: range (with margin), speed, jumps."""
        tr = self.tracks[j]
        fb = self.cfg.feedback
        lo, hi = self._range_lo[j], self._range_hi[j]
        if not lo <= f.position <= hi:
            self._fault(FaultCode.FEEDBACK_OUT_OF_RANGE, j, f"position {self._show(j, f.position)} outside "
                        f"{self._show(j, lo)}…{self._show(j, hi)}")
        if abs(f.velocity) > fb["jump_factor"] * self._a_max[j]:
            self._fault(FaultCode.FEEDBACK_JUMP, j, f"velocity {self._show(j, f.velocity)}/s is implausible")
        if tr.position_raw is not None:
            elapsed = max(t - tr.decoded_t, self.feedback_period_s)
            allowed = fb["jump_factor"] * self._a_max[j] * elapsed + fb["jump_counts"] * self._resolution[j]
            if abs(f.position - tr.position) > allowed:
                self._fault(FaultCode.FEEDBACK_JUMP, j, f"position jumped {self._show(j, f.position - tr.position)} "
                            f"in {elapsed * 1000:.0f} ms (at most {self._show(j, allowed)})")
        if f.status == NodeStatus.FAULT and tr.status != NodeStatus.FAULT:
            self._fault(FaultCode.NODE_FAULT, j, "the node reports a fault")
        # "Unchanged" allows for encoder noise: the reading must leave a band of a few counts.
        if tr.change_ref_raw is None or f.position_raw is None or abs(f.position_raw - tr.change_ref_raw) > self.stale_counts:
            tr.last_change_t = t
            tr.change_ref_raw = f.position_raw
        tr.position, tr.velocity, tr.status = f.position, f.velocity, f.status
        tr.position_raw, tr.decoded_t = f.position_raw, t
        tr.seen = True

    def _show(self, j: int, value: float) -> str:
        return f"{value:.2f} mm" if self.model.prismatic[j] else f"{math.degrees(value):.3f} deg"

    # --- update -----------------------------------------------------------------------

    def _check_feedback(self, now: float) -> None:
        if self.state in (S.STARTUP, S.WAITING):
            for j, tr in enumerate(self.tracks):
                if tr.status == NodeStatus.FAULT:
                    self._fault(FaultCode.NODE_FAULT, j, "the node reports a fault")
            return
        fb = self.cfg.feedback
        for j, tr in enumerate(self.tracks):
            age = now - tr.last_valid_t
            if age > self.max_age:
                if now - tr.last_any_t > self.max_age:
                    self._fault(FaultCode.FEEDBACK_SILENT, j, f"no frame for {age * 1000:.0f} ms")
                else:
                    self._fault(FaultCode.FEEDBACK_STALE, j, f"last valid frame {age * 1000:.0f} ms old")
            if (tr.moving_since is not None and now - tr.moving_since >= self.stale_s
                    and now - tr.last_change_t >= self.stale_s):
                self._fault(FaultCode.STALE_POSITION, j, f"encoder unchanged for {(now - tr.last_change_t) * 1000:.0f} ms "
                            "while commanded to move")
            if self.state in ENABLED_STATES and tr.status == NodeStatus.COMM_LOST_STOP:
                tr.comm_lost_cycles += 1
                if self.enabled_cycles > fb["comm_lost_grace_cycles"] and tr.comm_lost_cycles > fb["comm_lost_grace_cycles"]:
                    self._fault(FaultCode.NODE_COMM_LOST, j, "the node stopped: it reports comm-lost")
            else:
                tr.comm_lost_cycles = 0

    def healthy(self, now: float) -> tuple[bool, str]:
        """Every joint has fresh, valid, in-range feedback and no node reports a fault."""
        for j, tr in enumerate(self.tracks):
            name = f"joint {j + 1} ({self.model.joint_names[j]})"
            if not tr.seen or now - tr.last_valid_t > self.max_age:
                return False, f"{name}: no fresh valid feedback"
            if tr.bad_in_row:
                return False, f"{name}: its last frame was bad"
            if tr.status == NodeStatus.FAULT:
                return False, f"{name}: the node reports a fault"
            if not self._range_lo[j] <= tr.position <= self._range_hi[j]:
                return False, f"{name}: position out of range"
        return True, ""

    def _operator(self, frames: list[OperatorFrame], now: float) -> None:
        for f in frames:
            key = (f.counter, f.command, f.hole_index)
            if key == self._last_operator and now - self._last_operator_t < 1.0:
                continue  # the panel repeats a frame for robustness: act once
            self._last_operator, self._last_operator_t = key, now
            cmd = f.command
            if cmd == OperatorCommand.ESTOP:
                if self.state != S.ESTOP:
                    self._set_state(S.ESTOP, "emergency stop from the operator")
            elif cmd == OperatorCommand.RESET:
                if self.state in (S.FAULT, S.ESTOP):
                    ok, why = self.healthy(now)
                    if ok and not self._cycle_faults:
                        self.fault_code, self.fault_joint, self.fault_reason = FaultCode.NONE, 0, ""
                        self.hole_index = None
                        self._set_state(S.IDLE, "reset with healthy feedback")
                    else:
                        self._event(3, f"reset refused: {why or self._cycle_faults[0]}")
                else:
                    self._event(2, f"reset ignored in {self.state.name}")
            elif cmd == OperatorCommand.STOP:
                if self.state in ENABLED_STATES:
                    self._set_state(S.IDLE, "stop from the operator")
            elif cmd == OperatorCommand.SEEK:
                if not 0 <= f.hole_index < len(self.plan):
                    self._event(3, f"seek refused: no hole {f.hole_index} in plan {self.plan.name} "
                                f"({len(self.plan)} holes, 0…{len(self.plan) - 1})")
                elif self.state in (S.IDLE, S.SEEKING, S.ALIGNED):
                    self.hole_index = f.hole_index
                    hole = self.plan.holes[f.hole_index]
                    try:
                        self.controller.reset(self._q(), hole)
                    except Exception as exc:  # noqa: BLE001 - any controller failure is a fault
                        self._fault(FaultCode.CONTROLLER_ERROR, None, f"reset failed: {exc!r}")
                        continue
                    self.step_count = 0
                    self.aligned_count = 0
                    if self.state not in ENABLED_STATES:
                        self.enabled_cycles = 0
                    self._set_state(S.SEEKING, f"seek hole {f.hole_index} ({hole.id})")
                else:
                    self._event(3, f"seek refused in {self.state.name}")

    def _q(self) -> np.ndarray:
        return np.array([tr.position for tr in self.tracks])

    def _qd(self) -> np.ndarray:
        return np.array([tr.velocity for tr in self.tracks])

    # --- the cycle ----------------------------------------------------------------------

    def step(self, jitter_s: float = 0.0) -> dict:
        """One control cycle at the clock's current time; returns the cycle record."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        now = self.clock.now()
        self._cycle_faults: list[str] = []
        self.stats.cycles += 1
        rx_log, operator = self._read(now)
        self._check_feedback(now)
        if self.state == S.WAITING and all(now - tr.last_valid_t <= self.max_age for tr in self.tracks):
            self._set_state(S.IDLE, "valid feedback from all joints")
        self._operator(operator, now)

        q, qd = self._q(), self._qd()
        request = np.zeros(self.n)
        rates = np.zeros(self.n)
        acted = [[] for _ in range(self.n)]
        errors = None
        hole = self.plan.holes[self.hole_index] if self.hole_index is not None else None
        pose = forward(self.model, q) if np.all(np.isfinite(q)) else None
        if hole is not None and pose is not None:
            e = hole_errors(pose, hole.collar_mm, hole.toe_mm)
            errors = (e.current_mm, e.preview_mm, float(np.linalg.norm(e.current_mm)), float(np.linalg.norm(e.preview_mm)))
        if self.state in ENABLED_STATES:
            self.step_count += 1
            self.enabled_cycles += 1
            tol = self.cfg.alignment["tol_mm"]
            if self.state == S.SEEKING:
                try:
                    request = np.asarray(self.controller.command(q, hole, pose=pose), dtype=float)
                except Exception as exc:  # noqa: BLE001
                    self._fault(FaultCode.CONTROLLER_ERROR, None, f"command failed: {exc!r}")
                    request = np.full(self.n, np.nan)
            res = enforce(self.limit_params, request, q, qd, self.u_prev)
            acted = res.acted_names()
            if res.fault:
                self._fault(FaultCode.CONTROLLER_NONFINITE, None, f"non-finite request {request.tolist()}")
            elif self.state in ENABLED_STATES:
                rates = res.rates
            if self.state == S.SEEKING and errors is not None:
                # Aligned = within tolerance AND settled: a boom still moving when the rates drop to
                # zero coasts on through the valves' lag and dead time, out of tolerance.
                settled = bool(np.all(np.abs(rates) <= self.cfg.alignment["still_fraction"] * self.model.a_max))
                within = max(errors[2], errors[3]) <= tol
                self.aligned_count = self.aligned_count + 1 if within and settled else 0
                if self.aligned_count >= self.cfg.alignment["hold_cycles"]:
                    self._set_state(S.ALIGNED, f"within {tol:g} mm and settled for {self.aligned_count} cycles")
            elif self.state == S.ALIGNED and errors is not None and max(errors[2], errors[3]) > tol:
                self.aligned_count = 0
                self._set_state(S.SEEKING, f"drifted out of tolerance (collar {errors[2]:.1f} mm, toe "
                                f"{errors[3]:.1f} mm): seeking again")
        enable = self.state in ENABLED_STATES
        if not enable:
            rates = np.zeros(self.n)
        self.u_prev = rates.copy()
        frac = self.cfg.feedback["stale_rate_fraction"]
        for j, tr in enumerate(self.tracks):
            if enable and abs(rates[j]) >= frac * self.model.a_max[j]:
                if tr.moving_since is None:
                    tr.moving_since = now
            else:
                tr.moving_since = None

        # write
        tx_log = [self._send(self.codec.encode_command(j, float(rates[j]), enable, self.cmd_counters[j].next()))
                  for j in range(self.n)]
        if self.stats.cycles % self.cfg.timing["status_every_cycles"] == 0:
            tx_log.append(self._send(self._status_frame()))
            ce = errors[2] if errors else math.inf
            te = errors[3] if errors else math.inf
            tx_log.append(self._send(self.codec.encode_errors(ce, te, self.errors_counter.next())))
        if self.stats.drops["send_errors"] >= 3 * (self.n + 2):
            self._fault(FaultCode.BUS_ERROR, None, "sending fails")
        sent_ms = (time.perf_counter() - t0) * 1000.0  # frames in → frames out: the control latency

        record = {
            "t": now, "cycle": self.stats.cycles, "jitter_ms": jitter_s * 1000.0, "overruns": self.stats.overruns,
            "state": self.state.name, "fault": self.fault_reason, "fault_joint": self.fault_joint,
            "hole_index": self.hole_index, "hole_id": hole.id if hole is not None else None,
            "q": q.tolist(), "qd": qd.tolist(),
            "target_collar_mm": hole.collar_mm.tolist() if hole is not None else [],
            "target_toe_mm": hole.toe_mm.tolist() if hole is not None else [],
            "delta_current_mm": errors[0].tolist() if errors else [], "delta_preview_mm": errors[1].tolist() if errors else [],
            "controller_output": [x if math.isfinite(x) else str(x) for x in request.tolist()],
            "limited_output": rates.tolist(), "enable": enable, "limits_acted": acted,
            "faults": list(self._cycle_faults), "drops": dict(self.stats.drops), "step_count": self.step_count,
        }
        if self.log is not None:
            try:
                self._write_log(now, record, rx_log, tx_log, q, qd, pose)
            except OSError as exc:  # disk full, device gone: keep the machine safe, say so
                print(f"boomd: error: the log failed ({exc}); logging stopped", file=sys.stderr)
                self._fault(FaultCode.LOG_ERROR, None, f"log write failed: {exc}")
                try:
                    self.log.close()
                except OSError:
                    pass
                self.log = None
        self.t_prev_cycle = now
        record["compute_ms"] = (time.perf_counter() - t0) * 1000.0
        record["send_ms"] = sent_ms
        record["cpu_ms"] = (time.thread_time() - c0) * 1000.0  # without time lost to other processes
        if self.log is not None:
            # Housekeeping after the cycle's critical path: finish the chunk on its timer
            # (crash safety), rotate the file when due.
            try:
                self.log.maybe_flush()
            except OSError as exc:
                print(f"boomd: error: the log failed ({exc}); logging stopped", file=sys.stderr)
                self._fault(FaultCode.LOG_ERROR, None, f"log flush failed: {exc}")
                self.log = None
        self.last_record = record
        if self.on_cycle is not None:
            self.on_cycle(record)
        return record

    def _status_frame(self) -> can.Message:
        return self.codec.encode_status(self.state, self.fault_code, self.fault_joint, self.hole_index,
                                        self.step_count, self.status_counter.next())

    def _send(self, msg: can.Message) -> can.Message | None:
        try:
            self.bus.send(msg, timeout=0.005)
        except can.CanError:
            self.stats.drops["send_errors"] += 1
            return None
        return msg

    def _write_log(self, now, record, rx_log, tx_log, q, qd, pose) -> None:
        from boomd.mcaplog import frame_transforms, scene_update

        ns = self.clock.wall_ns(now)
        log = self.log
        rec = dict(record)
        # This cycle's compute time is known only after logging: the record carries the last one's.
        rec["compute_ms"] = self.last_record.get("compute_ms", 0.0)
        rec["cpu_ms"] = self.last_record.get("cpu_ms", 0.0)
        rec["send_ms"] = self.last_record.get("send_ms", 0.0)
        log.write("/boomd/cycle", ns, rec)
        if self.cfg.logging["raw_frames"]:
            log.write("/can/rx", ns, dict(rx_log, cycle=self.stats.cycles))
            log.write("/can/tx", ns, _frames(tx_log, now, self.stats.cycles))
        if pose is not None:
            log.write("/boomd/joint_states", ns, {"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
                                                  "name": list(self.model.joint_names), "position": q.tolist(),
                                                  "velocity": qd.tolist(), "unit": self.model.units()})
            if self.cfg.logging["transforms"]:
                log.write("/tf", ns, frame_transforms(self.model, q, ns))
                if self.stats.cycles % SCENE_EVERY == 1 or self.hole_index != self._scene_hole:
                    hole = self.plan.holes[self.hole_index] if self.hole_index is not None else None
                    self._scene_hole = self.hole_index
                    log.write("/boomd/scene", ns, scene_update(pose.frames, ns, *((hole.collar_mm, hole.toe_mm) if hole else ())))
        for level, text in self._events:
            log.event(ns, level, text)
        self._events.clear()

    # --- the schedule -------------------------------------------------------------------

    def run(self, max_cycles: int | None = None, install_signals: bool = True) -> int:
        """Open, cycle on absolute deadlines until stopped, shut down safely. Returns 0."""
        if install_signals and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self.request_stop)
            signal.signal(signal.SIGINT, self.request_stop)
        if self.bus is None or self.state == S.STARTUP:
            self.open()
        self._realtime()
        try:
            with collector_in_slack():
                schedule = CycleSchedule(self)
                while not self._stop.is_set() and (max_cycles is None or self.stats.cycles < max_cycles):
                    self.clock.sleep_until(schedule.deadline)
                    if self._stop.is_set():
                        break
                    schedule.serve()
        finally:
            self.shutdown("signal" if self._stop.is_set() else "cycle limit")
        return 0

    def _cycle(self, late: float) -> bool:
        """Run one cycle; True when it went wrong in a way that should starve the watchdog."""
        sends_before = self.stats.drops["send_errors"]
        self.step(late)
        return self.stats.drops["send_errors"] > sends_before

    def _watchdog(self, now: float) -> None:
        text = self.status_text()
        if text != self._last_status_text or now - self._status_sent_t >= 1.0:
            self.notifier.watchdog(text)
            self._last_status_text, self._status_sent_t = text, now
        else:
            self.notifier.watchdog()

    def _realtime(self) -> None:
        t = self.cfg.timing
        if not t["sched_fifo"]:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(t["sched_priority"]))
            self._event(2, f"SCHED_FIFO priority {t['sched_priority']}")
        except (PermissionError, OSError, AttributeError) as exc:
            self._event(3, f"SCHED_FIFO not permitted ({exc}); running with the normal scheduler")
            print(f"boomd: warning: SCHED_FIFO not permitted ({exc})", file=sys.stderr)


class CycleSchedule:
    """The daemon's 10 Hz absolute-deadline schedule, served one deadline at a time: `Daemon.run`
    serves it alone; a one-process HIL session (sim_bridge.session) serves it between the sim
    bridge's ticks on one thread. A cycle that starts a period or more late skips the missed
    deadlines (counted as overruns), never catches up; one that ends past its next deadline
    starves the systemd watchdog."""

    def __init__(self, daemon: Daemon):
        self.daemon = daemon
        self.period = daemon.dt
        self.deadline = daemon.clock.now()
        self._full_due = False

    def due_monotonic(self) -> float:
        return self.daemon.clock.to_monotonic(self.deadline)

    def serve(self) -> None:
        """Run the cycle that is due (call at or after `deadline`)."""
        daemon, clock, period, stats = self.daemon, self.daemon.clock, self.period, self.daemon.stats
        start = clock.now()
        late = start - self.deadline
        if late >= period:  # woke up after the next deadline: skip, never catch up
            missed = int(late // period)
            stats.overruns += missed
            self.deadline += missed * period
            late = start - self.deadline
        good = not daemon._cycle(late)
        self.deadline += period
        after = clock.now()
        if after > self.deadline:
            missed = int((after - self.deadline) // period) + 1
            stats.overruns += missed
            self.deadline += missed * period
            good = False
        if good:
            stats.good_cycles += 1
            daemon._watchdog(after)
        slack = self.deadline - clock.now()
        if slack > 0.3 * period:  # slack left: collect there
            gc.collect(0)
            if stats.cycles % 600 == 0:
                gc.collect(1)
            # The heap of the setup is frozen, so a full collection stays short (~15 ms here), but
            # at a time scale of 20 a whole period is 5 ms of wall time: it waits for a cycle with
            # that much slack in real seconds.
            self._full_due = self._full_due or stats.cycles % 6000 == 0
            if self._full_due and slack / clock.scale > FULL_COLLECTION_WALL_S:
                gc.collect(2)
                self._full_due = False


def _frames(messages, t: float, cycle: int) -> dict:
    """boomd.CanFrames, columnar (cheaper to encode than one object per frame)."""
    sent = [m for m in messages if m is not None]
    return {"cycle": cycle, "t_us": [int(t * 1e6)] * len(sent), "id": [m.arbitration_id for m in sent],
            "dlc": [m.dlc for m in sent], "data": [m.data.hex() for m in sent]}
