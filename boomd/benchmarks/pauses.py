"""A witness of pauses of the whole machine, for benchmarks of real-time schedules.

A process that does nothing but note how long each pass of a trivial loop took, pinned to a CPU
the work under test does not use: a pass of microseconds that took milliseconds means this CPU
did not run the process — on an otherwise idle CPU, the machine (a virtual machine's host, the
kernel's own work) paused it. Pauses it sees that overlap a late cycle of the daemon on the other
CPU tell a slow schedule from a paused machine. Spans are `time.monotonic()` seconds, the same
clock in every process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass

_LOOP = r"""
import os, sys, time
threshold = float(sys.argv[1])
out = sys.stdout
prev = time.monotonic()
out.write("ready\n")  # watching from prev on
out.flush()
while True:
    now = time.monotonic()
    if now - prev > threshold:
        out.write(f"{prev:.6f} {now:.6f}\n")
        out.flush()
    prev = now
"""


@dataclass
class Pauses:
    spans: list[tuple[float, float]]
    watched_s: float
    cpu: int | None

    def longer_than(self, seconds: float) -> list[tuple[float, float]]:
        return [(a, b) for a, b in self.spans if b - a > seconds]

    @property
    def paused_fraction(self) -> float:
        return sum(b - a for a, b in self.spans) / self.watched_s if self.watched_s > 0 else 0.0

    def overlapping(self, start: float, end: float, margin_s: float = 0.001) -> bool:
        return any(a - margin_s < end and start < b + margin_s for a, b in self.spans)


class PauseWitness:
    """with PauseWitness(cpu=1) as witness: ...; witness.result — the pauses seen meanwhile."""

    def __init__(self, cpu: int | None = None, threshold_s: float = 0.002):
        self.cpu = cpu
        self.threshold_s = threshold_s
        self.result: Pauses | None = None

    def __enter__(self) -> "PauseWitness":
        def pin():
            if self.cpu is not None and hasattr(os, "sched_setaffinity"):
                os.sched_setaffinity(0, {self.cpu})

        self._proc = subprocess.Popen([sys.executable, "-c", _LOOP, str(self.threshold_s)], stdout=subprocess.PIPE,
                                      text=True, preexec_fn=pin)
        if self._proc.stdout.readline().strip() != "ready":  # watching from here on
            raise RuntimeError("the pause witness did not start")
        self._t0 = time.monotonic()
        return self

    def __exit__(self, *exc) -> None:
        watched = time.monotonic() - self._t0
        self._proc.terminate()
        out, _ = self._proc.communicate(timeout=10)
        spans = []
        for line in out.splitlines():
            a, b = line.split()
            spans.append((float(a), float(b)))
        self.result = Pauses(spans, watched, self.cpu)


def other_cpu() -> tuple[int | None, int | None]:
    """(CPU for the work, CPU for the witness) when this process may use two, else (None, None)."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return (cpus[0], cpus[-1]) if len(cpus) >= 2 else (None, None)
