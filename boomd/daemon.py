"""The boomd daemon: the SPEC §7 state machine on a 10 Hz absolute-deadline schedule.

Each cycle is read → check → decide → write → log, as in ros2_control:
  read    drain the bus; every feedback frame is E2E-checked (CRC, alive counter) and time-stamped
          in daemon time, every valid one decoded and checked for plausibility;
          operator commands are queued;
  check   feedback freshness and node status;
  decide  operator commands applied, the controller asked (SEEKING only) and its request passed
          through the limit layer (`_output`), which alone decides what is sent; alignment judged;
  write   eight rate commands (zero with enable off unless SEEKING/ALIGNED), the status
          heartbeat, the error frame;
  log     the cycle record to MCAP; systemd is notified by the schedule.
The feedback checks themselves are the pure layer `boomd.feedback` (its docstring lists the
feedback faults), the rate limits the pure layer `boomd.limits`; this module owns the bus, the
clock, the log and the state machine.

States: STARTUP → WAITING (until valid feedback from all joints) → IDLE ⇄ SEEKING → ALIGNED
(within tolerance and settled for hold_cycles) → IDLE (stop) or SEEKING (next seek, or the boom
drifted out of tolerance); FAULT (latched until RESET with healthy feedback);
ESTOP (latched until RESET with healthy feedback); SHUTDOWN on SIGTERM/SIGINT.

Faults (FaultCode, reported in BoomdStatus with the joint), each latching FAULT at once: the
feedback faults of `boomd.feedback`, and
  CONTROLLER_NONFINITE / CONTROLLER_ERROR   the limit layer got NaN/inf, or the controller raised
  BUS_ERROR / LOG_ERROR bus-off error frame or sends failing / the log cannot be written
Bad frames are dropped and counted (Stats.drops, logged every cycle).

Time is daemon time from `boomd.clock` (a scaled monotonic clock; tests use a manual one).
"""

from __future__ import annotations

import gc
from collections import deque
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

from boomd import __version__, feedback
from boomd.can import AliveCounter, Codec, DaemonState, E2EError, FaultCode, OperatorCommand, OperatorFrame, open_bus
from boomd.clock import BusClock, collector_in_slack, make_clock
from boomd.config import Config, Resolved, resolve
from boomd.errors import BoomdError
from boomd.feedback import FeedbackParams
from boomd.kinematics import forward
from boomd.limits import Compensation, KeepOut, LimitParams, enforce, face_keep_out, nominal_valves, valve_flow_after
from boomd.mcaplog import EventThrottle
from boomd.notify import Notifier
from boomd.task import hole_errors, seek_start_tip_x_mm


S = DaemonState
ENABLED_STATES = (S.SEEKING, S.ALIGNED)
LATCHED = (S.FAULT, S.ESTOP, S.SHUTDOWN)
# Faults that blame a joint's encoder reading; a reset needs that reading to have changed since.
UNPROVEN_ENCODER = (FaultCode.STALE_POSITION, FaultCode.MOTION_DISAGREES)
CAN_ERR_BUSOFF = 0x40
MAX_FRAMES_PER_CYCLE = 2000  # a flood cannot hold the cycle in its read phase; the rest waits
FULL_COLLECTION_WALL_S = 0.03  # wall-clock slack a full garbage collection waits for
SCENE_EVERY = 5  # cycles between foxglove.SceneUpdate messages (and whenever the target changes)


@dataclass
class Cycle:
    """One cycle's working values, from the measured posture to the rates sent."""

    now: float
    q: np.ndarray
    qd: np.ndarray
    hole: object | None  # the plan's Hole being sought, if any
    pose: object | None  # FK of q (None while some joint is unknown)
    errors: tuple | None  # (delta_current_mm, delta_preview_mm, |current|, |preview|) toward the hole
    request: np.ndarray  # the controller's request (zero unless SEEKING)
    rates: np.ndarray  # what the limit layer allowed and is sent
    acted: list  # per joint, the limits that acted
    enable: bool = False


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
                 enable_log: bool | None = None, stop: threading.Event | None = None):
        self.cfg = config
        r = resolved or resolve(config)
        self.model, self.plan, self.controller = r.model, r.plan, r.controller
        self.codec = Codec(model=self.model)
        self._stop = stop if stop is not None else threading.Event()  # `boomd run` sets it from its signal handler
        # timing.clock: the monotonic clock (scaled by time_scale), or the sim bridge's BusClock frames
        self.clock = clock or make_clock(config.timing, config.bus, self.codec, stop=self._stop)
        self.dt = config.dt
        self.limit_params = LimitParams.from_config(config, self.model)
        self.compensation = Compensation.from_config(config, self.model)
        self.engaged = np.zeros(self.model.n_joints, dtype=np.int64)  # the compensation's hysteresis state
        # The valves' flow as the valve model has it from the rates sent (the face keep-out's coast).
        self.valves = nominal_valves(self.limit_params, self.model.n_joints)
        self.valve_flow = np.zeros(self.model.n_joints)
        self.seek_t = -math.inf  # when the current seek started (the precision time limit)
        self.start_tip_x_mm = -math.inf  # the bit's x when it started (the face keep-out plane)
        self._recent_q: deque = deque(maxlen=int(round(1.0 / self.dt)) + 1)  # one second of postures (stall report)
        self.feedback_params = FeedbackParams.from_config(config.feedback, self.model, self.codec, config.actuator)
        self._cycle_faults: list[str] = []
        self._suspect: dict[int, int | None] = {}  # joint → encoder reading when it was blamed
        self.n = self.model.n_joints
        self.tracks = feedback.new_tracks(self.feedback_params)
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
        self._last_operator: tuple | None = None
        self._last_operator_t = -math.inf
        self._events: list[tuple[int, str]] = []
        self._throttle = EventThrottle()
        self._event_t = -math.inf  # the current cycle's daemon time: what the throttle counts in (no clock read)
        self._last_status_text = ""
        self._status_sent_t = -math.inf
        self.last_record: dict = {}
        self.t_prev_cycle = -math.inf
        self.on_cycle = None  # test hook: called with each cycle record
        self.on_event = None  # called with (foxglove level, text) of each event: `boomd run` prints them
        self._scene_hole: int | None = -1
        self.live = None  # the Foxglove live view (boomd.live), opened by open() when foxglove.enabled
        self._encoded: dict[str, bytes] = {}  # topic → this cycle's logged message (for the live view)

    # --- setup and teardown -----------------------------------------------------------

    def open(self) -> None:
        """Open the bus and the log, tell systemd READY, enter WAITING."""
        if self.cfg.foxglove.get("enabled"):
            from boomd.live import LiveView

            self.live = LiveView.for_daemon(self)
        if self.bus is None:
            self.bus = open_bus(self.cfg.bus, self.codec.can_filters())
        if self.enable_log:
            from boomd.mcaplog import McapLog

            lg = self.cfg.logging
            try:
                self.log = McapLog(self.log_dir, self.log_metadata(), rotate_bytes=lg["rotate_mb"] * 1e6,
                                   rotate_s=lg["rotate_s"] / self.clock.scale, chunk_size=lg["chunk_kb"] * 1024,
                                   flush_interval_s=lg["flush_interval_s"] / self.clock.scale,
                                   keep_bytes=lg["keep_mb"] * 1e6, keep_s=lg["keep_days"] * 86400.0)
            except OSError as exc:
                if self._own_bus:
                    self.bus.shutdown()
                raise BoomdError(f"logging.dir {self.log_dir}: cannot write the log: {exc.strerror or exc}") from None
        self._set_state(S.WAITING, "bus open")
        watchdog = self.notifier.watchdog_interval_s()
        if watchdog is not None and watchdog < 3 * self.dt / self.clock.scale:
            self._event(3, f"systemd WatchdogSec {watchdog:g} s is under three cycles: expect restarts")
        # what the controller records of the limit layer it trained behind (a duck-typed one: nothing)
        trained = getattr(self.controller, "trained_behind", dict)().get("slew")
        if trained is not None and trained != self.limit_params.slew:
            self._event(3, f"the policy was trained behind limits.slew: {trained}, this daemon slews {self.limit_params.slew}: "
                           "it meets another limit layer than it learned with")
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
        if self.live is not None:
            self.live.close()
        self.notifier.close()

    def request_stop(self, *_args) -> None:
        self._stop.set()

    # --- state ------------------------------------------------------------------------

    def _event(self, level: int, text: str, key: str | None = None) -> None:
        """An event for the log and `on_event`, through the throttle: repeated ones (same key,
        by default the same text) become one count a second."""
        for level_, text_ in self._throttle.admit(self._event_t, level, text, key):
            self._emit(level_, text_)

    def _emit(self, level: int, text: str) -> None:
        self._events.append((level, text))
        if self.on_event is not None:
            self.on_event(level, text)

    def _set_state(self, new: DaemonState, why: str) -> None:
        if new != self.state:
            self._event(2 if new not in (S.FAULT, S.ESTOP) else 4, f"{self.state.name} -> {new.name}: {why}")
            self.state = new

    def _fault(self, code: FaultCode, joint: int | None, why: str) -> None:
        """Latch FAULT (the first cause is kept); ESTOP and SHUTDOWN stay as they are."""
        where = f" joint {joint + 1} ({self.model.joint_names[joint]})" if joint is not None else ""
        self._cycle_faults.append(f"{code.name}{where}: {why}")
        if code in UNPROVEN_ENCODER and joint is not None and joint not in self._suspect:
            self._suspect[joint] = self.tracks[joint].position_raw  # its reading now: it must change before a reset
        if self.state in LATCHED:
            return
        self.fault_code = code
        self.fault_joint = 0 if joint is None else joint + 1
        self.fault_reason = f"{code.name}{where}: {why}"
        self._set_state(S.FAULT, self.fault_reason)

    def _encoders_proven(self) -> tuple[bool, str]:
        """A joint whose encoder was blamed (stale, or motion that disagreed with the command) is
        trusted again only once its reading has changed: a frozen encoder looks exactly like a joint
        at rest, and a reset would let the next seek drive it blind. Move it by hand (manual mode)."""
        counts = self.feedback_params.stale_position_counts
        for j, ref in list(self._suspect.items()):
            raw = self.tracks[j].position_raw
            if ref is None or (raw is not None and abs(raw - ref) > counts):
                del self._suspect[j]
            else:
                return False, (f"joint {j + 1} ({self.model.joint_names[j]}): its encoder has not changed since the "
                               "fault; move the joint by hand to show it reads, then reset")
        return True, ""

    def status_text(self) -> str:
        hole = ""
        if self.hole_index is not None:
            hole = f" hole {self.hole_index} ({self.plan.holes[self.hole_index].id})"
        fault = f" fault {self.fault_reason}" if self.state == S.FAULT else ""
        return f"{self.state.name}{hole}{fault}"

    # --- read ---------------------------------------------------------------------------

    def _read(self, now: float) -> tuple[dict, list[OperatorFrame]]:
        """Drain the bus. Every feedback frame is E2E-checked (CRC, alive counter), and every valid
        one decoded and checked for plausibility in arrival order (`boomd.feedback`): a second
        sender interleaved on a joint's id shows in its counters and positions."""
        self._event_t = now
        rx_t: list[int] = []
        rx_id: list[int] = []
        rx_data: list[str] = []
        operator = []
        log_raw = self.log is not None and self.cfg.logging["raw_frames"]
        floor_t = self.t_prev_cycle if self.t_prev_cycle > -math.inf else now - self.dt
        p, tracks, drops = self.feedback_params, self.tracks, self.stats.drops
        kinds = self.codec._kind
        # Looked up once: the loop runs for every frame, ~80 a cycle.
        recv, from_wall = self.bus.recv, self.clock.from_wall
        check_e2e, decode_feedback = self.codec.check_e2e, self.codec.decode_feedback
        check_frame, check_reading = feedback.check_frame, feedback.check_reading
        for _ in range(MAX_FRAMES_PER_CYCLE):
            try:
                msg = recv(timeout=0.0)
            except can.CanError as exc:
                self._fault(FaultCode.BUS_ERROR, None, f"receive failed: {exc}")
                break
            if msg is None:
                break
            arrival = from_wall(msg.timestamp)
            t = now if arrival is None else min(max(arrival, floor_t), now)
            if log_raw:
                rx_t.append(int(t * 1e6))
                rx_id.append(msg.arbitration_id)
                rx_data.append(msg.data.hex())
            if msg.is_error_frame:
                drops["error_frames"] += 1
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
                try:
                    verdict = check_frame(p, tracks[j], j, t, check_e2e(msg.arbitration_id, msg.data))
                except E2EError as exc:
                    verdict = check_frame(p, tracks[j], j, t, None, exc.reason)
                if verdict.drop is not None:
                    drops[verdict.drop] += 1
                if verdict.fault is not None:
                    self._fault(*verdict.fault)
                if verdict.valid:
                    for fault in check_reading(p, tracks[j], decode_feedback(j, msg.data), t):
                        self._fault(*fault)
            elif name == "operator":
                try:
                    operator.append(self.codec.decode(msg))
                except E2EError as exc:
                    drops["operator_bad"] += 1
                    self._event(3, f"operator frame dropped: {exc}")
        else:
            drops["rx_backlog"] += 1  # the cap was hit: frames left for the next cycle
        rx_log = {"t_us": rx_t, "id": rx_id, "dlc": [len(d) // 2 for d in rx_data], "data": rx_data}
        return rx_log, operator

    # --- check --------------------------------------------------------------------------

    def _check(self, now: float) -> None:
        """The cycle's feedback checks (freshness, stale position, comm-lost); WAITING ends once
        every joint has sent valid feedback."""
        for fault in feedback.check_cycle(self.feedback_params, self.tracks, now,
                                          started=self.state not in (S.STARTUP, S.WAITING),
                                          enabled=self.state in ENABLED_STATES, enabled_cycles=self.enabled_cycles):
            self._fault(*fault)
        if self.state == S.WAITING and feedback.all_fresh(self.feedback_params, self.tracks, now):
            self._set_state(S.IDLE, "valid feedback from all joints")

    def healthy(self, now: float) -> tuple[bool, str]:
        """Every joint has fresh, valid, in-range feedback and no node reports a fault."""
        return feedback.healthy(self.feedback_params, self.tracks, now)

    # --- decide -------------------------------------------------------------------------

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
                    if ok:
                        ok, why = self._encoders_proven()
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
                        self.controller.reset(feedback.positions(self.tracks), hole)
                    except Exception as exc:  # noqa: BLE001 - any controller failure is a fault
                        self._fault(FaultCode.CONTROLLER_ERROR, None, f"reset failed: {exc!r}")
                        continue
                    self.step_count = 0
                    self.aligned_count = 0
                    self.seek_t = now
                    q_now = feedback.positions(self.tracks)
                    self.start_tip_x_mm = seek_start_tip_x_mm(self.model, q_now, unknown=math.inf)  # no feedback: no plane
                    self._recent_q.clear()
                    if self.state not in ENABLED_STATES:
                        self.enabled_cycles = 0
                    self._set_state(S.SEEKING, f"seek hole {f.hole_index} ({hole.id})")
                else:
                    self._event(3, f"seek refused in {self.state.name}")

    # --- the cycle ----------------------------------------------------------------------

    def step(self, jitter_s: float = 0.0) -> dict:
        """One control cycle at the clock's current time; returns the cycle record."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        now = self.clock.now()
        self._cycle_faults: list[str] = []
        self.stats.cycles += 1
        rx_log, operator = self._read(now)
        self._check(now)
        self._operator(operator, now)
        c = self._observe(now)
        self._decide(c)
        tx_log = self._write(c)
        sent_ms = (time.perf_counter() - t0) * 1000.0  # frames in → frames out: the control latency
        record = self._record(c, jitter_s)
        self._encoded = {}
        self._log(record, rx_log, tx_log, c)
        self.t_prev_cycle = now
        record["compute_ms"] = (time.perf_counter() - t0) * 1000.0
        record["send_ms"] = sent_ms
        record["cpu_ms"] = (time.thread_time() - c0) * 1000.0  # without time lost to other processes
        self._log_housekeeping()
        self.last_record = record
        if self.live is not None:  # a queue put: the live view's thread sends the log's bytes, or encodes
            self.live.publish(record, c.pose, self._encoded)
        if self.on_cycle is not None:
            self.on_cycle(record)
        return record

    def _observe(self, now: float) -> Cycle:
        """The measured posture, its FK and the errors toward the selected hole."""
        q, qd = feedback.positions(self.tracks), feedback.velocities(self.tracks)
        errors = None
        hole = self.plan.holes[self.hole_index] if self.hole_index is not None else None
        pose = forward(self.model, q) if np.all(np.isfinite(q)) else None
        if hole is not None and pose is not None:
            e = hole_errors(pose, hole.collar_mm, hole.toe_mm)
            errors = (e.current_mm, e.preview_mm, float(np.linalg.norm(e.current_mm)), float(np.linalg.norm(e.preview_mm)))
        return Cycle(now=now, q=q, qd=qd, hole=hole, pose=pose, errors=errors, request=np.zeros(self.n),
                     rates=np.zeros(self.n), acted=[[] for _ in range(self.n)])

    def _decide(self, c: Cycle) -> None:
        """SEEKING/ALIGNED: the controller's request, the limit layer's rates, the alignment
        verdict; in every other state zero rates with enable off."""
        if self.state in ENABLED_STATES:
            self.step_count += 1
            self.enabled_cycles += 1
            if self.state == S.SEEKING:
                c.request = self._request(c)
            self._output(c)
            self._align(c)
        c.enable = self.state in ENABLED_STATES
        if not c.enable:
            c.rates = np.zeros(self.n)
            self.engaged[:] = 0
        self.valve_flow = valve_flow_after(self.limit_params, self.valves, c.rates, self.u_prev, self.valve_flow)
        self.u_prev = c.rates.copy()
        feedback.note_command(self.feedback_params, self.tracks, c.rates, c.enable, c.now)

    def _request(self, c: Cycle) -> np.ndarray:
        """The controller's rates toward the hole (NaN, and a fault, when it raises)."""
        try:
            return np.asarray(self.controller.command(c.q, c.hole, pose=c.pose, previous=self.u_prev), dtype=float)
        except Exception as exc:  # noqa: BLE001
            self._fault(FaultCode.CONTROLLER_ERROR, None, f"command failed: {exc!r}")
            return np.full(self.n, np.nan)

    def _output(self, c: Cycle) -> None:
        """The limit layer alone decides the rates sent; a non-finite request faults."""
        keep_out = None
        if self.state == S.SEEKING and c.errors is not None:
            keep_out = self.keep_out_for(c.hole, c.pose, c.errors[2], self.start_tip_x_mm, self.valve_flow, self.u_prev)
        res = self.output_stage(c.request, c.q, c.qd, self.u_prev, self.engaged, keep_out)
        self.engaged = res.engaged
        c.acted = res.acted_names()
        if res.fault:
            self._fault(FaultCode.CONTROLLER_NONFINITE, None, f"non-finite request {c.request.tolist()}")
        elif self.state in ENABLED_STATES:
            c.rates = res.rates

    def output_stage(self, request, q, qd, u_prev, engaged, keep_out: KeepOut | None):
        """The limit layer with this config's compensation: what `_output` runs, and `boomd replay
        --rerun` with the logged state (u_prev, engaged, keep-out plane and valve flow)."""
        return enforce(self.limit_params, request, q, qd, u_prev, keep_out=keep_out, compensation=self.compensation,
                       engaged=engaged)

    def keep_out_for(self, hole, pose, collar_error_mm: float, start_tip_x_mm: float, valve_flow, u_prev) -> KeepOut | None:
        """This cycle's face keep-out from this config (`_output`, and `boomd replay --rerun` with the logged state)."""
        return face_keep_out(self.limit_params, self.cfg.output, self.model, hole.collar_mm[0], pose, collar_error_mm,
                             start_tip_x_mm, valve_flow, u_prev)

    def _align(self, c: Cycle) -> None:
        """SEEKING → ALIGNED once both errors are within the precision tolerances and the boom has
        settled, for hold_cycles; ALIGNED → SEEKING when it drifts past twice the tolerances; a seek
        that has not reached precision within time_limit_s ends (IDLE) with its residual and the
        joints that stalled."""
        errors, a = c.errors, self.cfg.alignment
        if errors is None:
            return
        collar_tol, toe_tol = a["precision_collar_mm"], a["precision_toe_mm"]
        self._recent_q.append(c.q)
        if self.state == S.SEEKING:
            # Settled too: a boom still moving when the rates drop to zero coasts on through the
            # valves' lag and dead time, out of tolerance.
            settled = bool(np.all(np.abs(c.rates) <= a["still_fraction"] * self.model.a_max))
            within = errors[2] <= collar_tol and errors[3] <= toe_tol
            self.aligned_count = self.aligned_count + 1 if within and settled else 0
            if self.aligned_count >= a["hold_cycles"]:
                self._set_state(S.ALIGNED, f"collar {errors[2]:.3f} mm, toe {errors[3]:.3f} mm (within {collar_tol:g} / "
                                f"{toe_tol:g} mm) and settled for {self.aligned_count} cycles")
            elif c.now - self.seek_t >= a["time_limit_s"]:
                self._set_state(S.IDLE, f"hole {c.hole.id}: precision not reached in {a['time_limit_s']:g} s: collar "
                                f"{errors[2]:.3f} mm, toe {errors[3]:.3f} mm (tolerances {collar_tol:g} / {toe_tol:g} mm); "
                                f"{self._stalled(c)}")
        elif self.state == S.ALIGNED and (errors[2] > 2 * collar_tol or errors[3] > 2 * toe_tol):
            self.aligned_count = 0
            self._set_state(S.SEEKING, f"drifted out of tolerance (collar {errors[2]:.3f} mm, toe "
                            f"{errors[3]:.3f} mm): seeking again")

    def _stalled(self, c: Cycle) -> str:
        """The joints asked to move that did not move over the last second (less than the stale check's
        counts), e.g. held by the valve deadband."""
        moved = np.abs(self._recent_q[-1] - self._recent_q[0])
        fp = self.feedback_params
        asked = np.abs(c.request) > 0.001 * self.model.a_max
        still = asked & (moved <= fp.stale_position_counts * np.array(fp.resolution))
        names = [f"{j + 1} ({self.model.joint_names[j]})" for j in np.flatnonzero(still)]
        return "joints asked to move that did not: " + (", ".join(names) if names else "none")

    # --- write ----------------------------------------------------------------------------

    def _write(self, c: Cycle) -> list[can.Message | None]:
        """Eight rate commands, every status_every_cycles the status and errors frames; sends that
        keep failing are a bus fault. Returns what was sent (None where a send failed)."""
        rates, enable, errors = c.rates, c.enable, c.errors
        tx_log = [self._send(self.codec.encode_command(j, float(rates[j]), enable, self.cmd_counters[j].next()))
                  for j in range(self.n)]
        if self.stats.cycles % self.cfg.timing["status_every_cycles"] == 0:
            tx_log.append(self._send(self._status_frame()))
            ce = errors[2] if errors else math.inf
            te = errors[3] if errors else math.inf
            tx_log.append(self._send(self.codec.encode_errors(ce, te, self.errors_counter.next())))
        if self.stats.drops["send_errors"] >= 3 * (self.n + 2):
            self._fault(FaultCode.BUS_ERROR, None, "sending fails")
        return tx_log

    # --- log ------------------------------------------------------------------------------

    def _record(self, c: Cycle, jitter_s: float) -> dict:
        """The cycle record (/boomd/cycle; `on_cycle` gets it too)."""
        hole, errors, request, rates = c.hole, c.errors, c.request, c.rates
        return {
            "t": c.now, "cycle": self.stats.cycles, "jitter_ms": jitter_s * 1000.0, "overruns": self.stats.overruns,
            "state": self.state.name, "fault": self.fault_reason, "fault_joint": self.fault_joint,
            "hole_index": self.hole_index, "hole_id": hole.id if hole is not None else None,
            "q": c.q.tolist(), "qd": c.qd.tolist(),
            "target_collar_mm": hole.collar_mm.tolist() if hole is not None else [],
            "target_toe_mm": hole.toe_mm.tolist() if hole is not None else [],
            "delta_current_mm": errors[0].tolist() if errors else [], "delta_preview_mm": errors[1].tolist() if errors else [],
            "controller_output": [x if math.isfinite(x) else str(x) for x in request.tolist()],
            "limited_output": rates.tolist(), "enable": c.enable, "limits_acted": c.acted,
            "faults": list(self._cycle_faults), "drops": dict(self.stats.drops), "step_count": self.step_count,
            # the output stage's state after this cycle (the compensation's hysteresis; sent rates = next u_prev)
            "output_state": {"engaged": self.engaged.tolist(), "start_tip_x_mm": self.start_tip_x_mm,
                             "seek_t": self.seek_t, "valve_flow": self.valve_flow.tolist()},
        }

    def _log(self, record: dict, rx_log: dict, tx_log: list, c: Cycle) -> None:
        """Write the cycle to the log; a log that fails stops logging and faults (the machine stays safe).
        First the counts of the events the throttle held back in windows that have closed."""
        for level, text in self._throttle.due(c.now):
            self._emit(level, text)
        if self.log is None:
            self._events.clear()  # told to on_event already; nothing keeps them
            return
        try:
            self._write_log(c.now, record, rx_log, tx_log, c.q, c.qd, c.pose)
        except OSError as exc:  # disk full, device gone: keep the machine safe, say so
            print(f"boomd: error: the log failed ({exc}); logging stopped", file=sys.stderr)
            self._fault(FaultCode.LOG_ERROR, None, f"log write failed: {exc}")
            try:
                self.log.close()
            except OSError:
                pass
            self.log = None

    def _log_housekeeping(self) -> None:
        """After the cycle's critical path: finish the chunk on its timer (crash safety), rotate
        the file when due."""
        if self.log is None:
            return
        try:
            self.log.maybe_flush(ahead_s=self.dt / self.clock.scale)
        except OSError as exc:
            print(f"boomd: error: the log failed ({exc}); logging stopped", file=sys.stderr)
            self._fault(FaultCode.LOG_ERROR, None, f"log flush failed: {exc}")
            self.log = None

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
        encoded = self._encoded  # what the live view sends too: the log's very bytes
        rec = dict(record)
        # This cycle's compute time is known only after logging: the record carries the last one's.
        rec["compute_ms"] = self.last_record.get("compute_ms", 0.0)
        rec["cpu_ms"] = self.last_record.get("cpu_ms", 0.0)
        rec["send_ms"] = self.last_record.get("send_ms", 0.0)
        encoded["/boomd/cycle"] = log.write("/boomd/cycle", ns, rec)
        if self.cfg.logging["raw_frames"]:
            log.write("/can/rx", ns, dict(rx_log, cycle=self.stats.cycles))
            log.write("/can/tx", ns, _frames(tx_log, now, self.stats.cycles))
        if pose is not None:
            log.write("/boomd/joint_states", ns, {"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
                                                  "name": list(self.model.joint_names), "position": q.tolist(),
                                                  "velocity": qd.tolist(), "unit": self.model.units()})
            if self.cfg.logging["transforms"]:
                encoded["/tf"] = log.write("/tf", ns, frame_transforms(self.model, q, ns))
                if self.stats.cycles % SCENE_EVERY == 1 or self.hole_index != self._scene_hole:
                    hole = self.plan.holes[self.hole_index] if self.hole_index is not None else None
                    self._scene_hole = self.hole_index
                    encoded["/boomd/scene"] = log.write("/boomd/scene", ns, scene_update(
                        pose.frames, ns, *((hole.collar_mm, hole.toe_mm) if hole else ())))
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
        if isinstance(self.clock, BusClock):
            self._event(3, "timing.clock is bus: cycles follow the sim bridge's BusClock frames (simulation only)")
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
            if isinstance(self.clock, BusClock):
                self.clock.close()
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
