"""The sim bridge: the plant and its eight joint nodes on a python-can bus, in scaled real time.

Every encoder period (10 ms of simulated time) the bridge reads the bus, runs the nodes' checks,
advances the physics (5 steps at 500 Hz by default) and sends the feedback frames. Simulated time
runs `time_scale` times faster than the monotonic clock, so a daemon started with the same scale
sees exactly the timing it would see on the machine. A daemon on another scale is detected from
the spacing of its command frames and refused: the nodes stop and report a fault.

    bridge = Bridge(load_bridge_config(), bus=can.Bus(interface="virtual", channel="boomd"))
    bridge.start()          # a thread; or bridge.run() in the foreground

On the bus clock (`run_on_bus_clock`, `start(clock="bus")`) there is no wall-clock schedule: the
bridge runs one daemon period of ticks, publishes the simulated time in a BusClock frame, and
waits until the daemon's frames of that cycle (eight rate commands, status, errors) have arrived
before it ticks on. A daemon on `timing.clock: bus` cycles on those frames: lock step across
processes, deterministic at whatever speed the machine allows.
"""

from __future__ import annotations

import gc
import threading
import time
from collections.abc import Callable
from collections import deque
from dataclasses import dataclass

import numpy as np

from boomd.can import AliveCounter, Codec, NodeStatus, open_bus
from boomd.clock import ScaledClock, collector_in_slack
from boomd.kinematics import forward
from boomd.task import CONTROL_HZ
from boomd.model import BoomModel, load_model
from sim_bridge.config import BridgeConfig
from sim_bridge.faults import Fault, FaultScript
from sim_bridge.nodes import JointNodes
from sim_bridge.plant import Plant

# A wake-up that finds ticks overdue runs them back to back (a batch per wake) while the oldest
# is at most this many encoder periods late: at 20× a period is 0.5 ms of real time, shorter than
# a GIL hand-off or the OS's sleep granularity, so slipping at the first late tick slipped most of
# the run. 3 periods (30 ms simulated) keep every feedback frame younger than the daemon's 50 ms
# max_age; later than that the schedule slips (counted) rather than burst through silence.
CATCH_UP_TICKS = 3
MISMATCH_WINDOW = 51  # command frames (50 gaps) the daemon's period is judged over
CLOCK_RESEND_S = 0.5  # wall seconds without the daemon's cycle before the BusClock frame is sent again


class TimeScaleMismatch(Exception):
    pass


@dataclass
class CycleSample:
    """One daemon cycle as the boom saw it: when joint 1's command arrived, the true posture."""

    t: float
    q: np.ndarray
    rates: np.ndarray  # the set-points the nodes accepted (after the enable logic)


class Bridge:
    def __init__(self, config: BridgeConfig, bus=None, faults: list[Fault] | None = None, model: BoomModel | None = None,
                 codec: Codec | None = None, check_time_scale: bool = True, record: bool = False,
                 daemon_rate_hz: float = CONTROL_HZ):
        self.config = config
        self.daemon_period_s = 1.0 / daemon_rate_hz  # the daemon's cycle (its timing.rate_hz), simulated time
        self.model = model or load_model(config.boom)
        self.codec = codec or Codec(model=self.model)
        self.plant = Plant(self.model, config)
        self.own_bus = bus is None
        self.bus = bus if bus is not None else open_bus(config.bus)
        self.faults = FaultScript(faults)
        self.nodes = JointNodes(self.plant, self.codec, self.bus, self.faults, config.comm_lost_timeout_s)
        self.nodes.on_event = self._event
        self.clock = ScaledClock(config.time_scale)
        self.check_time_scale = check_time_scale
        self.period_s = config.encoder.period_s
        self.events: list[tuple[float, str]] = []
        self.record = record
        self.cycles: list[CycleSample] = []
        self.late_ticks = 0  # ticks that started behind the wall-clock schedule
        self.max_late_s = 0.0
        self.slipped_s = 0.0  # simulated seconds the schedule slipped in all
        self.mismatch: str | None = None
        self._cmd_wall: deque[float] = deque(maxlen=MISMATCH_WINDOW)
        self._fault_marks = list(self.faults.transitions())
        self._stop = threading.Event()
        self._realtime = False
        self._schedule_start = 0.0
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.lock = threading.Lock()  # held while a tick runs: readers of the plant take it
        self.on_event = None  # callable(t, text) for each bridge event (injected faults, comm-lost, …)
        self.after_tick: list = []  # callables(t) run after each tick (the operator panel, progress)
        self.ticks_per_cycle = int(round(self.daemon_period_s / self.period_s))
        self.clock_counter = AliveCounter()
        self.clock_frames = 0  # BusClock frames sent (resends included)
        self.cycles_awaited = 0  # daemon cycles the bus clock waited for
        self._held: list = []  # frames read while waiting for the daemon's cycle: the next tick takes them

    # --- callbacks ---------------------------------------------------------------------

    def _event(self, t: float, text: str) -> None:
        self.events.append((round(t, 3), text))
        if self.on_event is not None:
            self.on_event(t, text)

    def _command_cycle(self, t: float, sent_wall_s: float = 0.0) -> None:
        if self.record:
            rates = np.array([node.output for node in self.nodes.logic])
            self.cycles.append(CycleSample(t, self.plant.q.copy(), rates))
        if not (self.check_time_scale and self._realtime) or self.mismatch:
            return  # stepped by hand (tests), there is no wall clock to compare with
        # When the frame was sent (python-can's timestamp, wall clock): independent of how
        # promptly this thread got to read it.
        self._cmd_wall.append(sent_wall_s or time.time())
        if len(self._cmd_wall) == self._cmd_wall.maxlen:
            gaps = np.diff(np.array(self._cmd_wall)) * self.clock.scale
            # A daemon on another scale cycles at another period from its first cycle on. One that
            # overruns skips cycles (longer gaps, never shorter), often in stretches (a paused or
            # starved machine): the lower quartile over 5 s of its cycles stays its period unless
            # it skips three in four for that long.
            period = float(np.percentile(gaps, 25))
            if not 0.6 * self.daemon_period_s <= period <= 1.6 * self.daemon_period_s:
                scale = self.clock.scale * self.daemon_period_s / period
                self.mismatch = (f"time scale mismatch: the daemon cycles every {period * 1000:.0f} ms of the bridge's "
                                 f"simulated time instead of {self.daemon_period_s * 1000:.0f} ms, so it runs at about "
                                 f"{scale:.2g}× while the bridge runs at {self.clock.scale:g}×; "
                                 "start both with the same --time-scale (or the daemon overruns most of its cycles)")
                self._event(t, self.mismatch)
                for j, node in enumerate(self.nodes.logic):
                    node.fault = True  # refuse to move: the daemon's timing would be wrong
                    self.plant.valves.hold(j)

    # --- one tick ----------------------------------------------------------------------

    def tick(self) -> None:
        """One encoder period: read the bus, node checks, physics, feedback."""
        with self.lock:
            t = self.plant.t
            while self._fault_marks and self._fault_marks[0][0] <= t + 1e-9:
                when, what, fault = self._fault_marks.pop(0)
                self._event(when, f"injected fault {what}: {fault.describe()}")
            held, self._held = self._held, []
            for msg in held:  # read while waiting for the daemon's cycle, in arrival order
                self.nodes.receive(msg, t)
            self.nodes.drain(t)
            if self.nodes.cycle_seen is not None:
                self._command_cycle(t, self.nodes.cycle_seen)
                self.nodes.cycle_seen = None
            self.nodes.check(t)
            self.plant.step(self.plant.steps_per_sample)
            t = self.plant.t
            self.nodes.feedback(t)
            self.nodes.flood(t, self.period_s)
        for hook in self.after_tick:
            hook(t)

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None) -> None:
        """Tick in scaled real time until `duration_s` of simulated time, `stop`, or `close()`."""
        stop = stop or self._stop
        self.begin_schedule()
        start = self.plant.t
        try:
            # Like the daemon: no collector pauses inside a tick (young objects are collected in
            # the slack after one, the heap of the setup is frozen).
            with collector_in_slack():
                while not stop.is_set() and not self._stop.is_set():
                    if duration_s is not None and self.plant.t - start >= duration_s - 1e-9:
                        break
                    delay = self.due_monotonic() - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    self.serve()
        except BaseException as exc:  # a thread has no one else to tell
            self.error = exc
            raise
        finally:
            self.end_schedule()

    def begin_schedule(self) -> None:
        """Start the scaled real-time schedule now: the tick due next is the plant's current time."""
        self.clock = ScaledClock(self.config.time_scale)
        self._schedule_start = self.plant.t
        self._realtime = True

    def end_schedule(self) -> None:
        self._realtime = False  # ticks from here on are stepped by hand: no time-scale check

    def due_monotonic(self) -> float:
        """When (time.monotonic()) the next tick is due."""
        return self.clock.to_monotonic(self.plant.t - self._schedule_start)

    def serve(self) -> None:
        """Run the tick that is due (call at or after `due_monotonic()`)."""
        due = self.plant.t - self._schedule_start
        late = self.clock.late_s(due)
        if late > CATCH_UP_TICKS * self.period_s:
            # Starved of CPU: a real boom cannot fall behind, and a burst of catch-up ticks
            # would be a stretch of simulated time with no commands in it. So the schedule
            # slips instead (counted; the demo reports it).
            self.late_ticks += 1
            self.max_late_s = max(self.max_late_s, late)
            self.clock.slip(late)
            self.slipped_s += late
        self.tick()
        if self.plant.n % 100 == 0 and (self.clock.late_s(self.plant.t - self._schedule_start) < -2 * self.period_s
                                        or self.plant.n % 5000 == 0):
            gc.collect(0)

    # --- the bus clock -------------------------------------------------------------------

    @property
    def tick_rate_hz(self) -> int:
        """The physics rate as a BusClock TickRate: simulated time is a whole number of its steps."""
        rate = self.plant.config.physics_hz
        if rate != int(rate):
            raise ValueError(f"physics rate {rate:g} Hz is not a whole number: the bus clock counts its steps")
        return int(rate)

    def publish_time(self) -> None:
        """The simulated time on the bus (BusClock): the plant's steps at the physics rate."""
        self.bus.send(self.codec.encode_clock(self.plant.n, self.tick_rate_hz, self.clock_counter.next()))
        self.clock_frames += 1

    def await_cycle(self, stop: threading.Event, poll_s: float = 0.05) -> bool:
        """Wait until the daemon's frames of the cycle at the published time have arrived: the eight
        rate commands, then its status and errors (it sends them last). They are held for the next
        tick, which takes them as its drain would. Sends the time again while the daemon is silent
        (one that opened its bus clock late). False when `stop` is set first."""
        codec = self.codec
        commands: set[int] = set()
        status = errors = False
        resend_at = time.monotonic() + CLOCK_RESEND_S
        while not (len(commands) == len(self.nodes.logic) and status and errors):
            if stop.is_set() or self._stop.is_set():
                return False
            msg = self.bus.recv(poll_s)
            if msg is None:
                if time.monotonic() >= resend_at:
                    self.publish_time()
                    resend_at = time.monotonic() + CLOCK_RESEND_S
                continue
            self._held.append(msg)
            kind = codec.kind(msg.arbitration_id) if not msg.is_error_frame else None
            if kind is None:
                continue
            if kind[0] == "command":
                commands.add(kind[1])
            status = status or kind[0] == "status"
            errors = errors or kind[0] == "errors"
        self.cycles_awaited += 1
        return True

    def run_on_bus_clock(self, duration_s: float | None = None, stop: threading.Event | None = None,
                         done: Callable[[], bool] | None = None) -> None:
        """Lock step over the bus: one daemon period of ticks, the time on the bus, the daemon's cycle;
        again until `duration_s` of simulated time, `done()` (checked between cycles), `stop` or `close()`.
        The order of one process's lock step (sim_bridge.session), so both give the same run."""
        stop = stop or self._stop
        start = self.plant.t
        self._realtime = False  # no wall clock: no time-scale check
        try:
            while not stop.is_set() and not self._stop.is_set():
                if duration_s is not None and self.plant.t - start >= duration_s - 1e-9:
                    break
                if done is not None and done():
                    break
                for _ in range(self.ticks_per_cycle):
                    self.tick()
                self.publish_time()
                if not self.await_cycle(stop):
                    break
        except BaseException as exc:  # a thread has no one else to tell
            self.error = exc
            raise

    def start(self, clock: str = "monotonic", done: Callable[[], bool] | None = None) -> "Bridge":
        """Run in a thread: on its scaled real-time schedule, or (`clock="bus"`) in lock step over the bus."""
        target = self.run if clock == "monotonic" else lambda: self.run_on_bus_clock(done=done)
        self._thread = threading.Thread(target=self._run_thread, args=(target,), name="sim-bridge", daemon=True)
        self._thread.start()
        return self

    def _run_thread(self, target) -> None:
        try:
            target()
        except BaseException:
            pass

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def close(self) -> None:
        self.stop()
        if self.own_bus:
            self.bus.shutdown()

    # --- manual mode -------------------------------------------------------------------------

    def drive_home(self, t: float | None = None, tol_fraction: float = 0.002) -> bool:
        """The operator drives the boom home by hand (the nodes' manual mode, the daemon IDLE):
        call each tick until it returns True. Rates at most a_max, so the daemon sees only
        plausible motion; daemon commands are ignored meanwhile."""
        model, plant = self.model, self.plant
        error = model.home - plant.q
        done = bool(np.all(np.abs(error) <= tol_fraction * (model.q_max - model.q_min)))
        rates = np.zeros(model.n_joints) if done else np.clip(2.0 * error, -model.a_max, model.a_max)
        self.plant.valves.set_manual(None if done else rates)
        return done

    # --- what the demo and tests read ------------------------------------------------------

    @property
    def t(self) -> float:
        return self.plant.t

    def true_pose(self):
        with self.lock:
            return forward(self.model, self.plant.q.copy())

    def node_status(self) -> list[int]:
        return [int(NodeStatus(n.status)) for n in self.nodes.logic]

    def summary(self) -> dict:
        return {
            "simulated_s": round(self.plant.t, 3),
            "time_scale": self.config.time_scale,
            "late_ticks": self.late_ticks,
            "max_late_ms": round(self.max_late_s * 1000, 2),
            "slipped_s": round(self.slipped_s, 3),
            "time_scale_mismatch": self.mismatch,
            "clock_frames": self.clock_frames,
            "cycles_awaited": self.cycles_awaited,
            "gain": [round(float(g), 4) for g in self.plant.valves.gain],
            **self.nodes.stats,
        }
