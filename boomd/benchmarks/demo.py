"""`boomd bench demo`: the HIL demo on the default plan, timed.

Rows:
- lock step (one process): bridge and daemon stepped alternately, as fast as the CPU goes;
  its simulated-to-wall ratio is the ceiling for any real-time scale on this machine;
- --time-scale 20, one process (what `boomd demo --time-scale 20` runs): python-can's virtual
  bus, the bridge and the daemon each on its own scaled clock and absolute-deadline schedule
  (the daemon's is `boomd.daemon.CycleSchedule`, what `Daemon.run` serves), one thread serving
  both. This row is judged against the target: the plan completes in under 3 minutes without
  daemon overruns. A pause witness (boomd.benchmarks.pauses) runs on the other CPU meanwhile: it
  tells overruns during pauses of the whole machine from overruns of the software;
- --time-scale 20, the daemon as its own process (`boomd run`) over python-can's udp_multicast
  bus, the bridge and panel in this one, as on the machine. Only on request (row 2): a multicast
  `sendto` costs ~40 µs a frame, so the bridge thread alone needs about a core at 20× and falls
  behind; the daemon, not paused with it, then sees silent nodes (FEEDBACK_SILENT) — from a
  few holes' worth of faults to no hole finished in 270 s, run to run.

At 20× a daemon period is 5 ms of wall time: any pause of the process longer than that is an
overrun, whatever the software does. The table prints the load average at the start of each row
and, for the judged row, the witness's pauses. `BOOMD_BENCH_DEMO_CASE` picks rows: `1`, `0,2`,
`all` (default `0,1`).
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

from boomd.benchmarks.pauses import PauseWitness, attribute_overruns, other_cpu, overrun_table
from boomd.config import packaged_rate_hz

TARGET_WALL_S = 180.0
TIME_SCALE = 20.0
DAEMON_PERIOD_S = 1.0 / (packaged_rate_hz() * TIME_SCALE)  # one daemon period of wall time at TIME_SCALE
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


def damon_state() -> str | None:
    """The kernel's DAMON memory monitor, when one runs: a suspect (not proven) for the pauses of
    a virtual machine, printed for the reader."""
    root = Path("/sys/kernel/mm/damon/admin/kdamonds")
    try:
        on = [d for d in sorted(root.iterdir()) if d.name.isdigit() and (d / "state").read_text().strip() == "on"]
    except OSError:
        return None
    if not on:
        return None
    parts = []
    for d in on:
        for ctx in sorted((d / "contexts").glob("[0-9]*")):
            try:
                sample_ms = int((ctx / "monitoring_attrs/intervals/sample_us").read_text()) / 1000
                ops = (ctx / "operations").read_text().strip()
                actions = [x.read_text().strip() for x in sorted(ctx.glob("schemes/[0-9]*/action"))]
            except (OSError, ValueError):
                continue
            parts.append(f"{ops}, sampling every {sample_ms:g} ms" + (f", action {'/'.join(actions)}" if actions else ""))
    return f"kernel DAMON on ({'; '.join(parts) or 'details unreadable'})"


def run(args) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    rows = []
    cases = [("lock step, one process", ["--time-scale", "max"]),
             (f"time scale {TIME_SCALE:g}, one process, virtual", ["--time-scale", str(TIME_SCALE),
                                                                  "--max-wall-s", str(1.5 * TARGET_WALL_S)]),
             (f"time scale {TIME_SCALE:g}, daemon process, udp_multicast",
              ["--time-scale", str(TIME_SCALE), "--bus", f"udp_multicast:{MULTICAST_GROUP},port={MULTICAST_PORT}",
               "--max-wall-s", str(1.5 * TARGET_WALL_S)])]
    chosen = os.environ.get("BOOMD_BENCH_DEMO_CASE", "")  # "1", "0,1,2", "all"; default rows 0 and 1
    wanted = {0, 1, 2} if chosen == "all" else {int(x) for x in chosen.split(",")} if chosen else {0, 1}
    with tempfile.TemporaryDirectory(prefix="boomd-bench-demo-") as tmp:
        for i, (name, extra) in enumerate(cases):
            if i not in wanted:
                continue
            load = os.getloadavg()[0]
            witness = None
            work_cpu, witness_cpu = other_cpu()
            if i == 1 and witness_cpu is not None:
                cpus = os.sched_getaffinity(0)
                os.sched_setaffinity(0, {work_cpu})
                try:
                    with PauseWitness(cpu=witness_cpu) as witness:
                        r = _demo(extra, Path(tmp) / f"case{i}")
                finally:
                    os.sched_setaffinity(0, cpus)
            else:
                r = _demo(extra, Path(tmp) / f"case{i}")
            s = r["summary"] or {}
            faults = [e for e in r["events"] if e["fault_code"] != "NONE"]
            rows.append({
                "case": name, "load": load, "holes": s.get("holes", 0), "finished": r["finished"],
                "wall_s": r["bench_wall_s"], "simulated_s": r["simulated_s"],
                "speed": r["simulated_s"] / r["bench_wall_s"], "overruns": r["daemon"].get("overruns"),
                "bridge_slips": r["bridge"].get("late_ticks"), "slipped_s": r["bridge"].get("slipped_s"),
                "faults": len(faults), "scale_refused": bool(r["bridge"].get("time_scale_mismatch")),
                "fault_kinds": sorted({e["fault_code"] for e in faults}),
                "eps_current_mm": s.get("eps_current_mm"), "eps_preview_mm": s.get("eps_preview_mm"),
                "aligned_fraction": s.get("aligned_fraction"),
                **(attribute_overruns(r["daemon"].get("overrun_spans_monotonic_s") or [], witness.result, DAEMON_PERIOD_S)
                   if witness is not None else {}),
            })
    print("| case | load avg | holes | done | wall s | simulated s | sim/wall | daemon overruns | bridge slips "
          "| slipped s | fault events | scale refused | ε_current mm | ε_preview mm | aligned |")
    print("|---|---:|---:|:-:|---:|---:|---:|---:|---:|---:|---:|:-:|---:|---:|---:|")
    for r in rows:
        def f(x, fmt):
            return "-" if x is None else format(x, fmt)
        print(f"| {r['case']} | {r['load']:.1f} | {r['holes']} | {'yes' if r['finished'] else 'no'} | {r['wall_s']:.1f} "
              f"| {r['simulated_s']:.1f} | {r['speed']:.1f}× | {f(r['overruns'], 'd')} | {f(r['bridge_slips'], 'd')} "
              f"| {f(r['slipped_s'], '.1f')} | {r['faults']} | {'yes' if r['scale_refused'] else 'no'} "
              f"| {f(r['eps_current_mm'], '.3f')} | {f(r['eps_preview_mm'], '.3f')} "
              f"| {f(100 * r['aligned_fraction'] if r['aligned_fraction'] is not None else None, '.1f')} % |")
    witnessed = [r for r in rows if "overruns_in_machine_pauses" in r]
    if witnessed:
        print("\n" + overrun_table(witnessed, DAEMON_PERIOD_S, f"at {TIME_SCALE:g}×"))
        damon = damon_state()
        if damon:
            print(f"this machine: {damon}")
    scaled = [r for r in rows if r["case"].startswith("time scale")]  # the one-process row first
    ok = True
    if scaled:
        r = scaled[0]
        ok = r["finished"] and r["overruns"] == 0 and r["wall_s"] < TARGET_WALL_S
        verdict = "meets" if ok else "MISSES"
        print(f"\ndefault plan at --time-scale {TIME_SCALE:g} ({r['case']}): {r['wall_s']:.1f} s wall, {r['overruns']} daemon overruns — "
              f"{verdict} the target (finished, 0 overruns, < {TARGET_WALL_S:g} s)")
        if "overruns_outside_pauses" in r:
            print(f"of the {r['overruns']} overruns, {r['overruns_in_machine_pauses']} fell in pauses of the whole machine "
                  f"(seen on the other CPU) and {r['overruns_outside_pauses']} outside them; faults seen: "
                  f"{', '.join(r['fault_kinds']) or 'none'}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0 if ok else 1
