"""`boomd bench flood`: a foreign-id flood while the daemon seeks (issue 11, item 6b).

The sim bridge's `bus_flood` fault (sim_bridge.faults) sends frames of a foreign id at each
rate in RATES_HZ, from below to well past what a 500 kbit/s bus carries (the capacity line is
computed from the CAN frame format), on python-can's virtual bus, while the daemon seeks the
default plan's first hole from home, in lock step. Per rate: the daemon's cycle compute time
(`compute_ms` of its cycle records: read → log, wall clock; `cpu_ms`: its thread's CPU time),
p50 / p99 / max, the cycles longer than one period at time scale 1 (the loop would miss 10 Hz),
the frames left unread by the per-cycle read cap (drops.rx_backlog) and the daemon's receive
queue after its last cycle (the backlog the cap leaves), and the faults the daemon found.

The machine pauses (up to ~160 ms): a pause witness on the other CPU (boomd.benchmarks.pauses)
runs beside the whole bench, and the cycles whose compute span overlaps a witnessed pause are
counted and left out of the "outside pauses" max, so a pause is not reported as a miss.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

RATES_HZ = (0, 1000, 2000, 4000, 8000, 16000, 24000, 32000)
FLOOD_AT_S = 2.0  # the daemon is seeking by then
FLOOD_S = 8.0
PER_FAULT_HZ = 16000.0  # sim_bridge.faults caps one bus_flood's rate_hz; higher rates add faults

# A classic CAN data frame with 8 data bytes and an 11-bit id: SOF 1, id 11, RTR 1, IDE 1, r0 1,
# DLC 4, data 64, CRC 15 (the stuffed part, 98 bits), CRC delimiter 1, ACK 2, EOF 7, then the
# 3-bit interframe space. Bit stuffing adds at most one bit per 4 after the first in the stuffed part.
STUFFED_BITS = 1 + 11 + 1 + 1 + 1 + 4 + 64 + 15
FRAME_BITS = STUFFED_BITS + 1 + 2 + 7 + 3
MAX_STUFF_BITS = (STUFFED_BITS - 1) // 4


def bus_capacity(bitrate: float) -> tuple[float, float]:
    """Frames/s of 8-byte standard frames a bus carries: (worst-case stuffing, no stuffing)."""
    return bitrate / (FRAME_BITS + MAX_STUFF_BITS), bitrate / FRAME_BITS


def machine_bitrate() -> float | None:
    """The machine's CAN bit rate, from the repository's systemd-networkd file for can0."""
    path = Path(__file__).resolve().parents[2] / "systemd" / "80-can0.network"
    try:
        for line in path.read_text().splitlines():
            key, _, value = line.partition("=")
            if key.strip() == "BitRate":
                value = value.strip().upper()
                scale = {"K": 1e3, "M": 1e6}.get(value[-1:], 1.0)
                return float(value.rstrip("KM")) * scale
    except OSError:
        return None
    return None


def run_rate(rate_hz: float) -> dict:
    from boomd.benchmarks.faults import Case, _fault, _Rig

    faults, left = [], float(rate_hz)
    while left > 0:
        part = min(left, PER_FAULT_HZ)
        faults.append(_fault(at_s=FLOOD_AT_S, kind="bus_flood", rate_hz=part, duration_s=FLOOD_S))
        left -= part
    case = Case("bus_flood", f"{rate_hz:g} frames/s", tuple(faults), at_s=FLOOD_AT_S, duration_s=FLOOD_S,
                run_s=FLOOD_AT_S + FLOOD_S + 0.5, expect="ignored")
    rig = _Rig(case)
    daemon = rig.daemon
    period_s = daemon.dt
    cycles = []  # (sim t, compute ms, cpu ms, monotonic end, receive queue after)
    on_cycle = daemon.on_cycle

    def hook(record):
        on_cycle(record)
        queue = getattr(daemon.bus, "queue", None)
        cycles.append((record["t"], record["compute_ms"], record["cpu_ms"], time.monotonic(),
                       queue.qsize() if queue is not None else None))

    daemon.on_cycle = hook
    wall0 = time.monotonic()
    result, _ = rig.run()
    wall = time.monotonic() - wall0
    flooded = [c for c in cycles if FLOOD_AT_S + daemon.dt <= c[0] <= FLOOD_AT_S + FLOOD_S]
    faults_seen = sorted({e.fault_code for e in result.events if e.source == "daemon" and e.fault_code != "NONE"})
    return {"rate_hz": rate_hz, "frames_per_cycle": rate_hz * period_s, "cycles": flooded, "period_ms": period_s * 1000,
            "flood_sent": rig.bridge.nodes.stats["flood_sent"], "rx_backlog": result.daemon["drops"]["rx_backlog"],
            "queue_after": flooded[-1][4] if flooded else None, "faults": faults_seen, "wall_s": wall,
            "states": sorted({st for _, _, st in rig.watch.cycles if st})}


def summarise(row: dict, pauses) -> dict:
    spans = [(end - ms / 1000.0, end) for _, ms, _, end, _ in row["cycles"]]
    compute = np.array([c[1] for c in row["cycles"]])
    cpu = np.array([c[2] for c in row["cycles"]])
    in_pause = np.array([pauses is not None and pauses.overlapping(a, b) for a, b in spans], bool)
    outside = compute[~in_pause] if len(compute) else compute
    period = row["period_ms"]

    def pct(x, q):
        return float(np.percentile(x, q)) if len(x) else None

    return {k: v for k, v in row.items() if k != "cycles"} | {
        "n_cycles": len(compute), "compute_p50_ms": pct(compute, 50), "compute_p99_ms": pct(compute, 99),
        "compute_max_ms": float(compute.max()) if len(compute) else None, "cpu_p50_ms": pct(cpu, 50),
        "cpu_p99_ms": pct(cpu, 99), "cpu_max_ms": float(cpu.max()) if len(cpu) else None,
        "cpu_over_period": int((cpu > period).sum()),
        "cycles_in_machine_pauses": int(in_pause.sum()),
        "compute_max_outside_pauses_ms": float(outside.max()) if len(outside) else None,
        "over_period": int((compute > period).sum()), "over_period_outside_pauses": int((outside > period).sum()),
    }


def run(args) -> int:
    from boomd.benchmarks.faults import _commit
    from boomd.benchmarks.pauses import PauseWitness, other_cpu

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    rates = [float(x) for x in os.environ.get("BOOMD_BENCH_FLOOD_RATES", "").split(",") if x] or list(RATES_HZ)
    work_cpu, witness_cpu = other_cpu()
    raw, pauses = [], None
    if witness_cpu is not None:
        cpus = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {work_cpu})
        try:
            with PauseWitness(cpu=witness_cpu) as witness:
                raw = [run_rate(r) for r in rates]
        finally:
            os.sched_setaffinity(0, cpus)
        pauses = witness.result
    else:
        raw = [run_rate(r) for r in rates]
    rows = [summarise(r, pauses) for r in raw]
    commit = _commit()
    bitrate = machine_bitrate()
    lo, hi = bus_capacity(bitrate) if bitrate else (None, None)
    print(f"Foreign-id flood (sim_bridge bus_flood) for {FLOOD_S:g} s while the daemon seeks, lock step, virtual bus; "
          f"commit {commit}.")
    if bitrate:
        print(f"A {bitrate / 1000:g} kbit/s bus (systemd/80-can0.network) carries {lo:,.0f}–{hi:,.0f} frames/s of 8-byte "
              f"standard frames ({FRAME_BITS + MAX_STUFF_BITS}–{FRAME_BITS} bits each, worst-case stuffing to none).\n")
    print("| flood frames/s | per cycle | past the bus's capacity | cycles | CPU p50 ms | CPU p99 ms | CPU max ms "
          "| wall p50 ms | wall p99 ms | wall max ms | cycles in witnessed gaps | wall max outside them ms "
          "| CPU > period | time scale it keeps (period / CPU max) | wall > period (outside gaps) | rx_backlog | receive queue after | faults | wall s |")
    print("|---:|---:|:-:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|")

    def f(x, fmt=".2f"):
        return "-" if x is None else format(x, fmt)

    for r in rows:
        past = "-" if lo is None else ("yes" if r["rate_hz"] > hi else "partly" if r["rate_hz"] > lo else "no")
        print(f"| {r['rate_hz']:,.0f} | {r['frames_per_cycle']:,.0f} | {past} | {r['n_cycles']} | {f(r['cpu_p50_ms'])} "
              f"| {f(r['cpu_p99_ms'])} | {f(r['cpu_max_ms'])} | {f(r['compute_p50_ms'])} | {f(r['compute_p99_ms'])} "
              f"| {f(r['compute_max_ms'])} | {r['cycles_in_machine_pauses']} | {f(r['compute_max_outside_pauses_ms'])} "
              f"| {r['cpu_over_period']} | {f(r['period_ms'] / r['cpu_max_ms'] if r['cpu_max_ms'] else None, '.0f')}× "
              f"| {r['over_period']} ({r['over_period_outside_pauses']}) "
              f"| {r['rx_backlog']} | {f(r['queue_after'], 'd')} | {', '.join(r['faults']) or 'none'} | {r['wall_s']:.1f} |")
    slow = [r for r in rows if r["cpu_over_period"]]
    behind = [r for r in rows if r["rx_backlog"]]
    period = rows[0]["period_ms"] if rows else 100.0
    print(f"\nCPU = the daemon thread's CPU time per cycle (what the software needs; other processes' load does not add "
          f"to it); wall = read → log on the wall clock, which includes preemption and machine pauses. The loop keeps "
          f"{1000 / period:g} Hz at time scale 1 as long as a cycle needs less than {period:g} ms: "
          + (f"it first needs more at {slow[0]['rate_hz']:,.0f} frames/s." if slow
             else f"true at every rate up to {rows[-1]['rate_hz']:,.0f} frames/s (CPU max {max(r['cpu_max_ms'] or 0 for r in rows):.1f} ms)."))
    if behind:
        print(f"The per-cycle read cap (boomd.daemon.MAX_FRAMES_PER_CYCLE) first leaves frames unread at "
              f"{behind[0]['rate_hz']:,.0f} frames/s: from there the receive queue grows, the feedback the daemon reads "
              "falls behind, and its motion checks fault (in lock step it stamps frames at its cycle time: it cannot see "
              "their age).")
    if pauses is not None:
        print(f"Gaps the pause witness on the other CPU saw meanwhile (machine pauses, or other processes' load on this "
              f"shared machine): {len(pauses.spans)} over 2 ms, "
              f"{len(pauses.longer_than(0.1))} over 100 ms, longest {1000 * max((b - a for a, b in pauses.spans), default=0):.0f} ms, "
              f"{100 * pauses.paused_fraction:.1f} % of the time.")
    if args.json:
        Path(args.json).write_text(json.dumps({"commit": commit, "bitrate": bitrate, "capacity_frames_s": [lo, hi],
                                               "rows": rows}, indent=2))
    return 0
