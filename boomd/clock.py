"""Daemon time: the monotonic clock, optionally scaled to run faster than real time.

Everything in the daemon that has a period or an age (the 10 Hz schedule, feedback age,
stale-position windows, ALIGNED hold) is in *daemon seconds*. `ScaledClock(scale)` makes one
daemon second last 1/scale real seconds, so with `timing.time_scale: 20` a 100 ms cycle takes
5 ms of wall time. A peer on the bus (the sim bridge, the test joint nodes) must run its own
periods on the same scale: 10 ms feedback becomes 10/scale ms of real time, and its 300 ms
comm-lost timeout becomes 300/scale ms. `boomd run --time-scale S` sets it from the command line.

`ManualClock` never sleeps: time moves only when the test advances it, so a test can step the
daemon cycle by cycle, deterministically.

`BusClock` follows the simulated time the sim bridge publishes on the bus (`BusClock` frames of
dbc/boom.dbc, as ROS nodes follow `/clock`): the daemon's cycle due at t runs once a frame says
the simulation reached t, and the bridge advances only when that cycle's frames have arrived, so
bridge and daemon run in lock step across processes, at whatever speed the machine allows
(`timing.clock: bus`; simulation only, never on the machine). Frame time stamps are not used:
python-can's socketcan ones are wall clock.

`collector_in_slack()` is the garbage-collector policy of every periodic loop here (the daemon's
schedule, the sim bridge's ticks, a one-process HIL session serving both): no automatic
collection inside a cycle; the loop collects young objects itself where it has slack.
"""

from __future__ import annotations

import contextlib
import gc
import math
import threading
import time

# timing.clock: which clock the daemon follows (boomd.config validates against this).
CLOCKS = ("monotonic", "bus")


class ScaledClock:
    def __init__(self, scale: float = 1.0):
        if not scale > 0:
            raise ValueError(f"time scale must be positive, got {scale}")
        self.scale = float(scale)
        self._m0 = time.monotonic()
        self._w0 = time.time()

    def now(self) -> float:
        """Daemon seconds since the clock was made (monotonic, scaled)."""
        return (time.monotonic() - self._m0) * self.scale

    def sleep_until(self, t: float) -> None:
        """Sleep until daemon time t (returns at once if it has passed)."""
        while True:
            remaining = (t - self.now()) / self.scale
            if remaining <= 0:
                return
            time.sleep(min(remaining, 0.1))

    def late_s(self, t: float) -> float:
        """How far (scaled seconds) the clock is past t; negative while t is ahead."""
        return self.now() - t

    def to_monotonic(self, t: float) -> float:
        """The time.monotonic() at which the clock reads t: loops on different clocks compare there."""
        return self._m0 + t / self.scale

    def slip(self, dt: float) -> None:
        """Move the origin so the clock reads dt (scaled seconds) less: a schedule that fell too far
        behind slips instead of bursting through the time it lost."""
        self._m0 += dt / self.scale

    def from_wall(self, wall_s: float) -> float | None:
        """Daemon time of a wall-clock timestamp (python-can's message timestamps)."""
        if not wall_s:
            return None
        return (wall_s - self._w0) * self.scale

    def wall_ns(self, t: float) -> int:
        """A wall-clock time stamp for daemon time t (log times; scaled runs stay consistent)."""
        return int((self._w0 + t) * 1e9) if self.scale == 1.0 else int(self._w0 * 1e9 + t * 1e9)


class ManualClock:
    """For tests: time stands still until `advance` or `sleep_until` moves it."""

    scale = 1.0

    def __init__(self, start: float = 0.0, epoch_s: float = 1.7e9):
        self.t = float(start)
        self.epoch_s = epoch_s

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)

    def from_wall(self, wall_s: float) -> float | None:
        return None  # unknown: the daemon takes the frame as arriving now

    def wall_ns(self, t: float) -> int:
        return int((self.epoch_s + t) * 1e9)


class BusClock:
    """Daemon time from the bus: the latest valid BusClock frame's simulated time.

    It reads on a connection of its own (only the BusClock id passes its filter), opened at once
    so that it listens before the daemon reports READY. Frames reach every connection in the order
    they were sent, so when the frame for t arrives, everything the bridge sent before it (the
    feedback of the period up to t) waits on the daemon's own connection. Nothing else moves it:
    `sleep_until` blocks until the bus reaches t, or until `stop` is set.
    """

    scale = 1.0  # daemon seconds per wall second is unknown; periods in wall time take it as 1
    EPS_S = 1e-6  # a deadline summed from periods (0.1 + 0.1 + …) may exceed the bridge's exact time by ulps

    def __init__(self, bus_config: dict, codec=None, stop: threading.Event | None = None, epoch_s: float | None = None):
        from boomd.can import Codec, E2EError, open_bus

        self.codec = codec or Codec()
        self._e2e_error = E2EError
        filters = [{"can_id": self.codec.CLOCK_ID, "can_mask": 0x7FF, "extended": False}]
        self.bus = open_bus(bus_config, filters)
        self.stop = stop if stop is not None else threading.Event()
        self.epoch_s = time.time() if epoch_s is None else epoch_s
        self.t: float | None = None  # None until the first frame
        self.frames = 0
        self.bad_frames = 0  # BusClock frames refused (CRC, length, a zero tick rate, time going back)

    def _receive(self, timeout_s: float) -> bool:
        """Read one frame (waiting at most timeout_s); True when it moved the clock."""
        msg = self.bus.recv(timeout_s)
        if msg is None or msg.arbitration_id != self.codec.CLOCK_ID or msg.is_extended_id:
            return False
        try:
            frame = self.codec.decode(msg)
        except self._e2e_error:
            self.bad_frames += 1
            return False
        if frame.tick_rate_hz == 0 or (self.t is not None and frame.t < self.t):
            self.bad_frames += 1
            return False
        self.t = frame.t
        self.frames += 1
        return True

    def wait_for(self, t: float, poll_s: float = 0.05) -> bool:
        """Block until the bus time reaches t (True) or `stop` is set (False)."""
        while self.t is None or self.t < t - self.EPS_S:
            if self.stop.is_set():
                return False
            self._receive(poll_s)
        return True

    def now(self) -> float:
        """The bus time: the latest frame's. Before the first frame it waits for one (the bus's time
        begins there); stopped before any, 0.0."""
        if self.t is None:
            self.wait_for(-math.inf)
        return 0.0 if self.t is None else self.t

    def sleep_until(self, t: float) -> None:
        self.wait_for(t)

    def from_wall(self, wall_s: float) -> float | None:
        return None  # a frame's wall-clock stamp says nothing of bus time: it arrived now

    def wall_ns(self, t: float) -> int:
        """Log times: the wall clock when the clock was made, plus bus time."""
        return int((self.epoch_s + t) * 1e9)

    def to_monotonic(self, t: float) -> float:
        return time.monotonic()  # a bus deadline has no place on the monotonic clock: due when it comes

    def close(self) -> None:
        self.bus.shutdown()


def make_clock(timing: dict, bus_config: dict, codec=None, stop: threading.Event | None = None):
    """The daemon's clock for its `timing` section: a ScaledClock, or a BusClock on `bus_config`."""
    if timing["clock"] == "bus":
        return BusClock(bus_config, codec, stop)
    return ScaledClock(timing["time_scale"])


@contextlib.contextmanager
def collector_in_slack():
    """No automatic garbage collection while the loop inside runs: the heap of the setup is frozen
    (so a full collection stays short) and the loop calls gc.collect itself where it has slack."""
    gc.collect()
    gc.freeze()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
        gc.unfreeze()
