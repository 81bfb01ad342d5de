"""Daemon time: the monotonic clock, optionally scaled to run faster than real time.

Everything in the daemon that has a period or an age (the 10 Hz schedule, feedback age,
stale-position windows, ALIGNED hold) is in *daemon seconds*. `ScaledClock(scale)` makes one
daemon second last 1/scale real seconds, so with `timing.time_scale: 20` a 100 ms cycle takes
5 ms of wall time. A peer on the bus (the sim bridge, the test joint nodes) must run its own
periods on the same scale: 10 ms feedback becomes 10/scale ms of real time, and its 300 ms
comm-lost timeout becomes 300/scale ms. `boomd run --time-scale S` sets it from the command line.

`ManualClock` never sleeps: time moves only when the test advances it, so a test can step the
daemon cycle by cycle, deterministically.

`collector_in_slack()` is the garbage-collector policy of every periodic loop here (the daemon's
schedule, the sim bridge's ticks, a one-process HIL session serving both): no automatic
collection inside a cycle; the loop collects young objects itself where it has slack.
"""

from __future__ import annotations

import contextlib
import gc
import time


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
