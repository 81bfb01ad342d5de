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

THRESHOLD_S = 0.002  # the witness's default: a pass of its loop longer than this is a pause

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
    def longest_s(self) -> float:
        return max((b - a for a, b in self.spans), default=0.0)

    @property
    def paused_fraction(self) -> float:
        return sum(b - a for a, b in self.spans) / self.watched_s if self.watched_s > 0 else 0.0

    def overlapping(self, start: float, end: float, margin_s: float = 0.001) -> bool:
        return any(a - margin_s < end and start < b + margin_s for a, b in self.spans)


class PauseWitness:
    """with PauseWitness(cpu=1) as witness: ...; witness.result — the pauses seen meanwhile."""

    def __init__(self, cpu: int | None = None, threshold_s: float = THRESHOLD_S):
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


def attribute_overruns(overrun_spans, pauses: Pauses, period_s: float, margin_s: float = 0.001) -> dict:
    """How many of a daemon's overruns, as (start, end, count) spans on the witness's clock, fell in
    a pause of the whole machine, and the pauses' own figures: how many exceeded one daemon period
    (`period_s` of wall time) or 10 ms, how far apart the long ones came, the longest, the time
    paused. The keys of a bench row, printed by overrun_table."""
    during = sum(n for a, b, n in overrun_spans if pauses.overlapping(a, b, margin_s=margin_s))
    total = sum(n for _, _, n in overrun_spans)
    long_pauses = pauses.longer_than(period_s)
    starts = [a for a, _ in long_pauses]
    gaps = sorted(b - a for a, b in zip(starts, starts[1:]))
    return {"overruns_in_machine_pauses": during, "overruns_outside_pauses": total - during,
            "pauses_over_period": len(long_pauses), "pauses_over_10ms": len(pauses.longer_than(0.01)),
            "pause_interval_median_ms": 1000 * gaps[len(gaps) // 2] if gaps else None,
            "longest_pause_ms": 1000 * pauses.longest_s, "paused_fraction": pauses.paused_fraction}


def overrun_table(rows: list[dict], period_s: float, period_what: str) -> str:
    """The markdown table of the rows that carry attribute_overruns' keys (with `case` and
    `overruns`), and a line on what a machine pause is; `period_what` says whose period
    `period_s` is (e.g. "at time scale 1")."""
    period = f"{1000 * period_s:g} ms"
    lines = [f"| case | daemon overruns | during machine pauses | outside them | machine pauses > {period} "
             f"| pauses > 10 ms | longest ms | time paused | median ms between pauses > {period} |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        median = r["pause_interval_median_ms"]
        lines.append(f"| {r['case']} | {r['overruns']} | {r['overruns_in_machine_pauses']} | {r['overruns_outside_pauses']} "
                     f"| {r['pauses_over_period']} | {r['pauses_over_10ms']} | {r['longest_pause_ms']:.1f} "
                     f"| {100 * r['paused_fraction']:.2f} % | {'-' if median is None else format(median, '.0f')} |")
    lines += ["", f"machine pauses: gaps of more than {1000 * THRESHOLD_S:g} ms in a bare loop on another CPU of this "
              f"machine (boomd.benchmarks.pauses); > {period} is one daemon period {period_what}."]
    return "\n".join(lines)
