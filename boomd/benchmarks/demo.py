"""`boomd bench demo`: the HIL demo on the default plan, timed.

Rows:
- lock step (one process): bridge and daemon stepped alternately, as fast as the CPU goes;
  its simulated-to-wall ratio is the ceiling for any real-time scale on this machine;
- --time-scale 20, one process (the default `boomd demo`): python-can's virtual bus, the bridge
  and the daemon (`Daemon.run`, its absolute-deadline 10 Hz schedule) each on its own scaled
  clock in its own thread. This row is judged against the target — the plan completes in under
  3 minutes without daemon overruns: it is what `boomd demo --time-scale 20` runs on this
  machine, whose cross-process buses (below) cost far more per frame than the machine's CAN;
- --time-scale 20, the daemon as its own process (`boomd run`) over python-can's udp_multicast
  bus, the bridge and panel in this one: both on their own clocks, as on the machine
  (informative: bounded by udp_multicast's send cost, see below).

What it costs (measured on this machine): the bridge ~0.1 ms of CPU per 10 ms tick on the
virtual bus, ~0.55 ms on udp_multicast (a multicast `sendto` takes ~40 µs per frame), so at 20×
the bridge alone needs about a core on udp_multicast; the daemon's cycle (about 80 frames
received and E2E-checked, controller, limits, log) needs a second one. In one process the two
share one interpreter lock: lock step spends ~1.9 ms of CPU on ten ticks and ~1.1 ms on one
daemon cycle (3 ms per 100 ms simulated; 20× leaves 5 ms), but the same work interleaved in two
threads costs ~50 % more per tick and per cycle (lock hand-offs every 0.5 ms, caches shared with
the other thread), ~4.5 ms of the 5: the one-process row runs at the edge of 20×, so any stall
is a daemon overrun or a bridge slip. vcan (socketcan) sends are far cheaper.

`BOOMD_BENCH_DEMO_CASE=N` runs only row N (0, 1 or 2). The load of the machine matters (everything here shares its CPUs): the table prints the load
average at the start of each row.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile
import time
from pathlib import Path

TARGET_WALL_S = 180.0
TIME_SCALE = 20.0
MULTICAST_GROUP = "239.74.163.20"
MULTICAST_PORT = 43190  # not python-can's default: Linux hands every group on a port to every socket on it


def _demo(extra: list[str], log_dir: Path) -> dict:
    from boomd.commands import demo

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    demo.add_parser(sub)
    out = log_dir / "demo.json"
    args = parser.parse_args(["demo", "--log-dir", str(log_dir), "--json", str(out), "--quiet", *extra])
    t0 = time.monotonic()
    with contextlib.redirect_stdout(io.StringIO()):  # the demo's own table: only ours is printed
        code = demo.run(args)
    wall = time.monotonic() - t0
    result = json.loads(out.read_text())
    result["exit_status"], result["bench_wall_s"] = code, wall
    return result


def run(args) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    rows = []
    cases = [("lock step, one process", ["--time-scale", "max"]),
             (f"time scale {TIME_SCALE:g}, one process, virtual", ["--time-scale", str(TIME_SCALE),
                                                                  "--max-wall-s", str(1.5 * TARGET_WALL_S)]),
             (f"time scale {TIME_SCALE:g}, daemon process, udp_multicast",
              ["--time-scale", str(TIME_SCALE), "--bus", f"udp_multicast:{MULTICAST_GROUP},port={MULTICAST_PORT}",
               "--max-wall-s", str(1.5 * TARGET_WALL_S)])]
    only = os.environ.get("BOOMD_BENCH_DEMO_CASE")  # "0", "1" or "2": only that row
    only = int(only) if only not in (None, "") else None
    with tempfile.TemporaryDirectory(prefix="boomd-bench-demo-") as tmp:
        for i, (name, extra) in enumerate(cases):
            if only is not None and i != only:
                continue
            load = os.getloadavg()[0]
            r = _demo(extra, Path(tmp) / f"case{i}")
            s = r["summary"] or {}
            faults = [e for e in r["events"] if e["fault_code"] != "NONE"]
            rows.append({
                "case": name, "load": load, "holes": s.get("holes", 0), "finished": r["finished"],
                "wall_s": r["bench_wall_s"], "simulated_s": r["simulated_s"],
                "speed": r["simulated_s"] / r["bench_wall_s"], "overruns": r["daemon"].get("overruns"),
                "bridge_slips": r["bridge"].get("late_ticks"), "slipped_s": r["bridge"].get("slipped_s"),
                "faults": len(faults),
                "eps_current_mm": s.get("eps_current_mm"), "eps_preview_mm": s.get("eps_preview_mm"),
                "aligned_fraction": s.get("aligned_fraction"),
            })
    print("| case | load avg | holes | done | wall s | simulated s | sim/wall | daemon overruns | bridge slips "
          "| slipped s | fault events | ε_current mm | ε_preview mm | aligned |")
    print("|---|---:|---:|:-:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        def f(x, fmt):
            return "-" if x is None else format(x, fmt)
        print(f"| {r['case']} | {r['load']:.1f} | {r['holes']} | {'yes' if r['finished'] else 'no'} | {r['wall_s']:.1f} "
              f"| {r['simulated_s']:.1f} | {r['speed']:.1f}× | {f(r['overruns'], 'd')} | {f(r['bridge_slips'], 'd')} "
              f"| {f(r['slipped_s'], '.1f')} | {r['faults']} | {f(r['eps_current_mm'], '.3f')} | {f(r['eps_preview_mm'], '.3f')} "
              f"| {f(100 * r['aligned_fraction'] if r['aligned_fraction'] is not None else None, '.1f')} % |")
    scaled = [r for r in rows if r["case"].startswith("time scale")]  # the one-process row first
    ok = True
    if scaled:
        r = scaled[0]
        ok = r["finished"] and r["overruns"] == 0 and r["wall_s"] < TARGET_WALL_S
        verdict = "meets" if ok else "MISSES"
        print(f"\ndefault plan at --time-scale {TIME_SCALE:g} ({r['case']}): {r['wall_s']:.1f} s wall, {r['overruns']} daemon overruns — "
              f"{verdict} the target (finished, 0 overruns, < {TARGET_WALL_S:g} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0 if ok else 1
