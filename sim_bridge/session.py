"""A HIL session: the sim bridge, the real boomd daemon and the operator panel on one CAN bus.

Two ways to run them together:

- **scaled real time** (`time_scale=K`): the bridge ticks on its clock, the daemon runs its own
  absolute-deadline schedule (`boomd.daemon.CycleSchedule`, what `Daemon.run` serves) on a
  `boomd.clock.ScaledClock` of the same scale, each only sees the other's frames on the bus — as
  on the machine. One thread serves both schedules, whichever is due first; with
  `daemon_process=True` the daemon is `boomd run` in its own process. Needs the CPU to keep up:
  what is late is counted (daemon overruns, bridge slips) and reported.
- **lock step** (`time_scale=None`): one thread steps the bridge ten encoder periods, then one
  daemon cycle (`Daemon.step` on a `ManualClock`), and so on: the same frames, codec, checks,
  limits and log, deterministic and as fast as the CPU allows, whatever else the machine runs.
  Tests and the accuracy report use it.
- **lock step on the bus clock** (`time_scale=None, clock="bus"`): the same order across the
  bus: the bridge ticks one daemon period, publishes the simulated time in a BusClock frame and
  waits for the daemon's frames of that cycle; the daemon (`timing.clock: bus`,
  `boomd.clock.BusClock`) runs its cycle when the frame comes. With `daemon_process=True` the
  daemon is `boomd run` in its own process (over socketcan:vcan0, udp_multicast), started first
  and waited for (systemd's READY=1 on a socket of this session) so that it hears the first
  feedback; else a thread of this process. The same frames in the same order as lock step in one
  process, so the same run, whatever the speed of the machine.

The daemon is boomd.daemon.Daemon unchanged; the bridge never reads its state (only the panel
and the progress line read the bus, like an operator would).
"""

from __future__ import annotations

import os
import socket
import sys
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path

from boomd.can import DaemonState, FaultCode, value_name
from boomd.clock import collector_in_slack
from sim_bridge.bridge import Bridge
from boomd.task import ALIGN_TOL_MM
from sim_bridge.config import BridgeConfig, actuator_assumption_warnings
from sim_bridge.operator_panel import OperatorPanel


@dataclass
class Event:
    t: float  # simulated seconds since the run started
    state: str  # the daemon's state at that moment
    fault_code: str  # FaultCode name, NONE when none
    reason: str
    source: str  # daemon | bridge | operator

    def to_dict(self) -> dict:
        return {"t": round(self.t, 3), "state": self.state, "fault_code": self.fault_code, "reason": self.reason,
                "source": self.source}


@dataclass
class SessionResult:
    wall_s: float
    simulated_s: float
    finished: bool
    daemon: dict
    bridge: dict
    events: list[Event] = field(default_factory=list)
    log_paths: list[str] = field(default_factory=list)


class Session:
    def __init__(self, daemon_config, bridge_config: BridgeConfig, faults=None, time_scale: float | None = None,
                 bus: dict | None = None, log_dir=None, hole_indices: list[int] | None = None,
                 panel_options: dict | None = None, progress=None, max_simulated_s: float | None = None,
                 max_holes: int | None = None, daemon_process: bool = False, max_wall_s: float | None = None,
                 clock: str = "monotonic"):
        from boomd.clock import ManualClock, ScaledClock
        from boomd.config import resolve
        from boomd.daemon import Daemon

        self.lockstep = time_scale is None
        self.bus_clock = clock == "bus"
        if self.bus_clock and not self.lockstep:
            raise ValueError("the bus clock is lock step: no time scale")
        if self.lockstep and daemon_process and not self.bus_clock:
            raise ValueError("lock step across processes needs the bus clock")
        scale = 1.0 if self.lockstep else float(time_scale)
        bus = dict(bus or {"interface": "virtual", "channel": f"boomd-demo-{uuid.uuid4().hex[:8]}"})
        if "channel" not in bus:
            bus["channel"] = daemon_config.bus["channel"] if bus["interface"] == daemon_config.bus["interface"] else "boomd"
        daemon_config.bus = {k: v for k, v in daemon_config.bus.items() if k not in ("interface", "channel", "options")} | bus
        daemon_config.timing["time_scale"] = scale
        daemon_config.timing["clock"] = clock
        if self.bus_clock:
            daemon_config.timing["status_every_cycles"] = 1  # each cycle ends with status and errors
        resolved = resolve(daemon_config)
        self.model, self.plan = resolved.model, resolved.plan
        self.tol_mm = ALIGN_TOL_MM  # the paper's "steps to align" metric; the daemon's ALIGNED is its precision rule
        self.precision_mm = (daemon_config.alignment["precision_collar_mm"], daemon_config.alignment["precision_toe_mm"])
        self.assumption_warnings = actuator_assumption_warnings(daemon_config, bridge_config)
        for line in self.assumption_warnings:
            print(f"boomd demo: warning: {line}", file=sys.stderr)
        self.controller_info = resolved.controller.describe()
        self.controller_spec = daemon_config.controller_spec()
        self.time_scale = scale
        self.log_dir = Path(log_dir) if log_dir is not None else Path(daemon_config.logging["dir"])
        # The simulated boom is the bridge config's `boom:` where it names one (a rig's calibration
        # measured against a daemon on another), else the daemon's model.
        self.bridge = Bridge(bridge_config.with_overrides(time_scale=scale, bus=bus), faults=faults,
                             model=None if bridge_config.boom else self.model,
                             record=True, daemon_rate_hz=daemon_config.timing["rate_hz"])
        self.process = None
        self.daemon = None
        self.clock = None if self.bus_clock else ManualClock() if self.lockstep else ScaledClock(scale)
        if daemon_process:
            self.daemon_config_path = self._write_daemon_config(daemon_config)
        else:
            self.daemon = Daemon(daemon_config, resolved, clock=self.clock, log_dir=log_dir)  # None: its BusClock
            self.clock = self.daemon.clock
            self.daemon.on_cycle = self._on_cycle
        indices = hole_indices if hole_indices is not None else list(range(len(self.plan)))
        if max_holes is not None:
            indices = indices[:max_holes]
        self.hole_indices = indices
        self.panel = OperatorPanel(self.bridge.codec, None, [self.plan.holes[i].id for i in indices],
                                   on_event=self._panel_event, plan_indices=indices,
                                   **(panel_options or {})).host(self.bridge)
        self.events: list[Event] = []
        self._state = None
        self._last_fault_keys: set[str] = set()
        self.progress = progress
        self.max_simulated_s = max_simulated_s
        self.max_wall_s = max_wall_s
        self._t0_wall = time.monotonic()
        self.bridge.on_event = self._bridge_event
        self.records = 0
        self.last_record: dict = {}
        self._time_offset = 0.0  # bridge time − daemon time (a daemon in its own process)
        self.overrun_spans: list[tuple[float, float, int]] = []  # (from, to, cycles missed), monotonic s

    def _write_daemon_config(self, config) -> Path:
        """The daemon's config as a file for `boomd run` in its own process (paths made absolute)."""
        import copy

        import yaml

        raw = copy.deepcopy(config.raw)
        raw["bus"] = dict(config.bus)
        raw["controller"] = config.controller_spec()
        for key in ("model", "plan"):
            value = getattr(config, key)
            raw[key] = None if value is None else str(config.path(value).resolve())
        raw["timing"]["time_scale"] = self.time_scale
        raw["timing"]["clock"] = config.timing["clock"]
        raw["timing"]["status_every_cycles"] = config.timing["status_every_cycles"]
        raw["logging"]["dir"] = str(self.log_dir.resolve())
        raw["systemd"]["notify"] = self.bus_clock  # READY=1 tells this session that the daemon listens
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / "daemon-config.yaml"
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
        return path

    # --- events ------------------------------------------------------------------------

    def _now(self) -> float:
        return self.bridge.t

    def _add(self, t, reason, source, fault_code=None):
        state = self._state or "STARTUP"
        self.events.append(Event(t, state, fault_code or "NONE", reason, source))

    def _on_cycle(self, record: dict) -> None:
        """Every daemon state change, and every fault the daemon detected (its reason text)."""
        self.records += 1
        self.last_record = record
        # In one thread the bridge's time; the daemon's own on the bus clock (the same number) or elsewhere.
        t = self._now() if self.daemon is not None and not self.bus_clock else record["t"] + self._time_offset
        state, fault = record["state"], record["fault"]
        if state != self._state:
            self._state = state
            reason = fault if state == "FAULT" and fault else f"daemon enters {state}"
            self.events.append(Event(t, state, _code(fault) if state == "FAULT" else "NONE", reason, "daemon"))
        # A latched fault is reported again each cycle: list a fault when its cause (code and
        # joint) was not there the cycle before.
        keys = {text.split(":", 1)[0] for text in record["faults"]}
        for text in record["faults"]:
            key = text.split(":", 1)[0]
            if key in self._last_fault_keys:
                continue
            if not (self.events and self.events[-1].reason == text and self.events[-1].t == t):
                self.events.append(Event(t, state, _code(text), text, "daemon"))
        self._last_fault_keys = keys

    def _bridge_event(self, t: float, text: str) -> None:
        self._add(t, text, "bridge")

    def _panel_event(self, t: float, text: str) -> None:
        self._add(t, text, "operator")

    # --- running -------------------------------------------------------------------------

    def run(self) -> SessionResult:
        self.bridge.after_tick.append(self._panel_poll)
        t0 = self._t0_wall = time.monotonic()
        try:
            if self.bus_clock and self.daemon is not None:
                self._run_bus_clock_thread()
            elif self.lockstep and self.daemon is not None:
                self._run_lockstep()
            elif self.daemon is None:
                self._run_process()
            else:
                self._run_realtime()
        finally:
            self._close()
        daemon = self.daemon_stats()
        return SessionResult(
            wall_s=time.monotonic() - t0, simulated_s=self.bridge.t, finished=self.panel.finished, daemon=daemon,
            bridge=self.bridge.summary() | {"mode": self.mode},
            events=sorted(self.events, key=lambda e: e.t), log_paths=self.log_paths())

    @property
    def mode(self) -> str:
        if self.bus_clock:
            return "lock step on the bus clock, daemon " + ("in its own process" if self.daemon is None else "in a thread")
        if self.lockstep:
            return "lock step"
        return "scaled real time, daemon in its own process" if self.daemon is None else "scaled real time, one process"

    def daemon_stats(self) -> dict:
        if self.daemon is not None:
            s = self.daemon.stats
            return {"cycles": s.cycles, "overruns": s.overruns, "good_cycles": s.good_cycles, "drops": dict(s.drops),
                    "time_scale": None if self.lockstep else self.time_scale,
                    "overrun_spans_monotonic_s": [[round(a, 6), round(b, 6), n] for a, b, n in self.overrun_spans]}
        last = self.last_record
        return {"cycles": last.get("cycle", 0), "overruns": last.get("overruns", 0), "drops": last.get("drops", {}),
                "time_scale": self.time_scale, "exit_status": self.process.returncode if self.process else None}

    def _panel_poll(self, t: float) -> None:
        self.panel.poll(t)

    def _limit_reached(self) -> bool:
        if self.max_wall_s is not None and time.monotonic() - self._t0_wall >= self.max_wall_s:
            return True
        return self.max_simulated_s is not None and self.bridge.t >= self.max_simulated_s

    def _run_lockstep(self) -> None:
        daemon, bridge = self.daemon, self.bridge
        ticks = int(round(bridge.daemon_period_s / bridge.period_s))
        daemon.open()
        self._start_truth_log()
        # The daemon's clock and the bridge's simulated time are the same number.
        while not self.panel.finished and not self._limit_reached():
            for _ in range(ticks):
                bridge.tick()
            self.clock.sleep_until(bridge.t)
            daemon.step()
            if self.progress is not None:
                self.progress(self)
        self._finish_in_process()

    def _finish_in_process(self) -> None:
        """The daemon's safe shutdown, then one daemon period of ticks: the nodes read its frames."""
        self._log_truth(final=True)
        if self._log_truth in self.bridge.after_tick:
            self.bridge.after_tick.remove(self._log_truth)  # the log closes now
        self.daemon.shutdown("demo finished")
        for _ in range(int(round(self.bridge.daemon_period_s / self.bridge.period_s))):
            self.bridge.tick()

    def _run_bus_clock_thread(self) -> None:
        """The daemon's own `run` (its BusClock schedule) in a thread, the bridge's bus-clock lock step
        in this one. The truth log is left out: the two threads would write the daemon's log at once."""
        import threading

        daemon, bridge = self.daemon, self.bridge
        daemon.open()
        thread = threading.Thread(target=daemon.run, kwargs={"install_signals": False}, name="boomd-daemon", daemon=True)
        thread.start()
        stop = threading.Event()
        if self.progress is not None:
            bridge.after_tick.append(lambda _t: self.progress(self))
        bridge.after_tick.append(lambda _t: stop.set() if self._limit_reached() else None)
        try:
            bridge.run_on_bus_clock(stop=stop, done=lambda: self.panel.finished)
        finally:
            daemon.request_stop()  # its clock wakes, it shuts down safely: zero rates, enable off
            thread.join(timeout=30)
            for _ in range(bridge.ticks_per_cycle):
                bridge.tick()  # the nodes read its last frames

    def _await_ready(self, sock, timeout_s: float = 300.0) -> None:
        """Until the daemon process says READY=1 (systemd's notify protocol): its bus and its bus clock
        are open, so it hears the bridge from the first feedback frame on."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.process.poll() is not None:
                raise RuntimeError(f"the daemon exited ({self.process.returncode}) before READY; see {self.log_dir / 'daemon.stderr'}")
            try:
                if b"READY=1" in sock.recv(4096).split(b"\n"):
                    return
            except TimeoutError:
                continue
        raise RuntimeError(f"the daemon was not READY within {timeout_s:g} s")

    def _run_realtime(self) -> None:
        """Bridge and daemon each on its own scaled clock and absolute-deadline schedule, served by
        one thread. The bridge goes first whenever a tick is due (on the machine the boom never
        waits for the controller; after a pause of the whole process the daemon then reads the
        feedback of the moment it resumed, as it would there), else whichever is due first.
        Two threads would contend for the one interpreter lock: measured, interleaving made a
        tick and a cycle cost ~50 % more CPU than here, and a cycle could wait tens of ms for the
        lock (results/bench/demo.md)."""
        from boomd.daemon import CycleSchedule

        daemon, bridge = self.daemon, self.bridge
        daemon.open()
        self._start_truth_log()
        bridge.begin_schedule()
        cycles = self.cycle_schedule = CycleSchedule(daemon)

        def serve_cycle():
            self._serve_cycle(cycles)

        next_progress = time.monotonic()
        try:
            with collector_in_slack():
                while not self.panel.finished and not self._limit_reached():
                    now = time.monotonic()
                    tick_due, cycle_due = bridge.due_monotonic(), cycles.due_monotonic()
                    due_at, serve = (tick_due, bridge.serve) if bridge_first(now, tick_due, cycle_due) else (cycle_due, serve_cycle)
                    if self.progress is not None and now >= next_progress and due_at - now > 0.0002:
                        self.progress(self)  # in the slack before the next deadline
                        next_progress = now + 0.05
                        continue
                    if due_at > now:
                        wait_until(due_at)
                        continue  # choose again: the machine may have paused this process meanwhile
                    serve()
        finally:
            bridge.end_schedule()
            self._finish_in_process()

    def _serve_cycle(self, cycles) -> None:
        """One daemon cycle; an overrun is kept with its time span (time.monotonic()), so that a
        benchmark can tell overruns of the software from pauses of the whole machine."""
        due, before = cycles.due_monotonic(), self.daemon.stats.overruns
        cycles.serve()
        missed = self.daemon.stats.overruns - before
        if missed:
            self.overrun_spans.append((due, time.monotonic(), missed))

    def _run_process(self) -> None:
        """`boomd run` in its own process (another core), the bridge and panel here."""
        import signal
        import subprocess

        stderr = open(self.log_dir / "daemon.stderr", "w")
        self._started_wall = time.time()
        env, ready = dict(os.environ), None
        if self.bus_clock:  # a notify socket of this session's own (abstract namespace)
            ready = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            name = f"boomd-session-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            ready.bind("\0" + name)
            ready.settimeout(0.2)
            env["NOTIFY_SOCKET"] = "@" + name
        self.process = subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(self.daemon_config_path)],
                                        stdout=stderr, stderr=subprocess.STDOUT, env=env)
        try:
            if ready is not None:
                try:
                    self._await_ready(ready)
                finally:
                    ready.close()  # later notifications fail quietly (boomd.notify never blocks)
                self.bridge.start(clock="bus", done=lambda: self.panel.finished)
            else:
                self.bridge.start()
            while not self.panel.finished and not self._limit_reached() and self.process.poll() is None:
                time.sleep(0.05)
                if self.progress is not None:
                    self.progress(self)
                if self.bridge.error is not None:
                    raise self.bridge.error
        finally:
            if self.process.poll() is None:
                self.process.send_signal(signal.SIGTERM)  # safe frames, log closed, exit 0
                try:
                    self.process.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()
            time.sleep(0.05)
            self.bridge.stop()
            stderr.close()
        self._read_daemon_log()

    def _read_daemon_log(self) -> None:
        """Events and counters of a daemon that ran in its own process, from its MCAP log."""
        records = []
        for path in self.log_paths():
            records += cycle_records(path)
        if not records:
            return
        seeking = next((r["t"] for r in records if r["state"] == "SEEKING"), None)
        first = self.panel.visits[0].start_s if self.panel.visits else None
        if self.bus_clock:
            self._time_offset = 0.0  # one clock: the daemon's times are the bridge's
        elif seeking is not None and first is not None:
            self._time_offset = first - seeking  # both see the first SEEKING within a cycle
        for r in records:
            self._on_cycle(r)

    def _start_truth_log(self) -> None:
        """The simulator's true posture (and the panel's hole visits) on their own channels of the
        daemon's log, so that `boomd replay` reproduces the demo's per-hole true errors."""
        from boomd.mcaplog import SIM_TOPICS

        self._truth_logged = self._visits_logged = 0
        if self.daemon.log is not None:
            self.daemon.log.add_topics(SIM_TOPICS)
            self.bridge.after_tick.append(self._log_truth)  # after the panel's poll

    def _log_truth(self, _t: float | None = None, final: bool = False) -> None:
        log = self.daemon.log
        if log is None or not hasattr(self, "_truth_logged"):
            return
        ns = self.daemon.clock.wall_ns(self.daemon.clock.now())
        for c in self.bridge.cycles[self._truth_logged:]:
            log.write("/sim/true_q", ns, {"t": c.t, "q": c.q.tolist(), "rates": c.rates.tolist()})
        self._truth_logged = len(self.bridge.cycles)
        visits = self.panel.visits
        while self._visits_logged < len(visits) and (final or visits[self._visits_logged].end_s is not None):
            log.write("/sim/visit", ns, asdict(visits[self._visits_logged]))
            self._visits_logged += 1

    def _close(self) -> None:
        self.bridge.close()

    def log_paths(self) -> list[str]:
        if self.daemon is None:
            started = getattr(self, "_started_wall", time.time())
            return [str(p) for p in sorted(self.log_dir.glob("*.mcap")) if p.stat().st_mtime >= started - 1.0]
        log = self.daemon.log
        if log is None:
            return []
        paths = getattr(log, "paths", None)
        if paths:
            return [str(p) for p in paths]
        return [str(log.path)] if getattr(log, "path", None) else []

    # --- what the progress line shows --------------------------------------------------------

    def status_line(self) -> str:
        p = self.panel
        s = p.status
        n = len(self.hole_indices)
        done = min(p.index, n)
        hole = self.plan.holes[self.hole_indices[min(p.index, n - 1)]].id
        state = value_name(DaemonState, s.state) if s else "—"
        err = f"collar {p.errors.collar_error_mm:7.1f} mm toe {p.errors.toe_error_mm:7.1f} mm" if p.errors else ""
        step = f"step {s.step_count:4d}" if s else ""
        fault = f" {value_name(FaultCode, s.fault_code)}" if s and s.fault_code else ""
        overruns = self.daemon.stats.overruns if self.daemon is not None else "?"
        late = "" if self.lockstep else f" overruns {overruns} slips {self.bridge.late_ticks}"
        return (f"hole {done + (0 if p.finished else 1)}/{n} {hole} {state}{fault} {step} {err} | "
                f"sim {self.bridge.t:7.1f} s{late}")


def bridge_first(now: float, tick_due: float, cycle_due: float) -> bool:
    """Whether the bridge's tick goes before the daemon's cycle: when it is due no later than the
    cycle, or overdue at all (the boom never waits for the controller)."""
    return tick_due <= max(now, cycle_due)


SPIN_S = 0.002  # waits shorter than this spin instead of sleeping


def wait_until(monotonic_s: float) -> None:
    """Sleep until shortly before, then spin. At 20× a tick is due every 0.5 ms: sleeping that
    long halts the (virtual) CPU, and the wake-ups — cache and frequency lost with them — made
    the same tick and cycle cost ~60 % more than in lock step (a one-off profile of 100
    simulated seconds on this machine, not a benchmark)."""
    delay = monotonic_s - time.monotonic()
    if delay > SPIN_S:
        time.sleep(delay - SPIN_S)
    while time.monotonic() < monotonic_s:
        pass


def cycle_records(path, topic: str = "/boomd/cycle") -> list[dict]:
    """The daemon's cycle records of one MCAP file, up to its last whole record. Like
    boomd.mcaplog.read_log, but decodes only this topic (a long run logs ~100 raw frames a cycle)."""
    import json

    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out, wanted = [], set()
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, record_size_limit=1 << 30).records:
                if isinstance(record, Channel) and record.topic == topic:
                    wanted.add(record.id)
                elif isinstance(record, Message) and record.channel_id in wanted:
                    out.append(json.loads(record.data))
        except Exception:  # noqa: BLE001 - a file cut short: keep what was whole
            pass
    return out


def _code(text: str) -> str:
    """The FaultCode name a daemon fault text starts with ("FEEDBACK_SILENT joint 1 …: …")."""
    head = text.split(":", 1)[0].split(" ", 1)[0]
    return head if head in FaultCode.__members__ else "NONE"


def result_paths(directory) -> list[Path]:
    return sorted(Path(directory).glob("*.mcap"))
