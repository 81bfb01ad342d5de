"""`boomd bench vcan`: the HIL demo over real SocketCAN (vcan0), the daemon as its own process.

Rows (`boomd demo --bus socketcan:vcan0` on the first holes of the default plan):
- **bus clock**: lock step over the bus (`--clock bus`): the bridge publishes simulated time, the
  daemon follows it; as fast as the machine allows, deterministic, no overrun possible. Its
  simulated-to-wall ratio is the ceiling for a real-time run on the same machine;
- **time scale 1**: real time, as on the machine: the bridge and `boomd run` each on the monotonic
  clock and its own schedule. Whatever is late is counted: daemon overruns, bridge slips, and the
  faults the daemon raised (a node that looks silent because the bridge fell behind).

Where this kernel has no CAN (no vcan0), both rows run inside User-Mode Linux
(`scripts/vcan/run-in-uml`, one guest CPU for bridge, panel and daemon), as in CI. A pause
witness (`boomd.benchmarks.pauses`) on another CPU of this machine watches the real-time row:
its overruns are told apart into those during a pause of the whole machine and those outside.
The daemon's overruns come from its MCAP log (cycle records, logged at wall-clock times), the
witness's pauses from this machine's monotonic clock; both are compared in wall-clock time (the
guest's clock is this machine's).

`BOOMD_BENCH_VCAN_HOLES` (default 3) sets the holes; `BOOMD_VCAN=host|uml` and
`BOOMD_VCAN_CHANNEL` as for scripts/vcan/test.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from boomd.benchmarks.pauses import PauseWitness, attribute_overruns, other_cpu, overrun_table
from boomd.config import packaged_rate_hz
from boomd.errors import BoomdError

REPO = Path(__file__).resolve().parents[2]
PERIOD_S = 1.0 / packaged_rate_hz()  # a daemon period at time scale 1: a longer pause is an overrun anyway


def _where(channel: str) -> str:
    mode = os.environ.get("BOOMD_VCAN", "auto")
    if mode == "auto":
        mode = "host" if Path(f"/sys/class/net/{channel}").is_dir() else "uml"
    if mode not in ("host", "uml"):
        raise BoomdError(f"BOOMD_VCAN={mode}: expected auto, host or uml")
    if mode == "uml" and not (REPO / "scripts" / "vcan" / "run-in-uml").is_file():
        raise BoomdError(f"no {channel} here and no scripts/vcan/run-in-uml (a checkout's) to run User-Mode Linux")
    return mode


def _demo(where: str, channel: str, holes: int, out_dir: Path, extra: list[str], cpu: int | None) -> tuple[dict, float]:
    out = out_dir / "demo.json"
    cmd = [sys.executable, "-m", "boomd", "demo", "--bus", f"socketcan:{channel}", "--holes", str(holes), "--quiet",
           "--log-dir", str(out_dir), "--json", str(out), *extra]
    if where == "uml":
        cmd = [str(REPO / "scripts" / "vcan" / "run-in-uml"), *cmd]

    def pin():
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})

    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, preexec_fn=pin)
    wall = time.monotonic() - t0
    if not out.is_file():
        raise BoomdError(f"the demo wrote no summary (exit {proc.returncode}): {(proc.stderr or proc.stdout)[-800:]}")
    return json.loads(out.read_text()), wall


def overrun_spans(log_paths: list[str]) -> list[tuple[float, float, int]]:
    """(from, to, cycles missed) in wall-clock seconds, from the daemon's cycle records: the cycles
    between two records whose overrun count rose."""
    from mcap.reader import make_reader

    spans, prev = [], None
    for path in log_paths:
        try:
            with open(path, "rb") as f:
                for _schema, _channel, message in make_reader(f).iter_messages(topics=["/boomd/cycle"]):
                    record = json.loads(message.data)
                    now = (message.log_time / 1e9, record.get("overruns", 0))
                    if prev is not None and now[1] > prev[1]:
                        spans.append((prev[0], now[0], now[1] - prev[1]))
                    prev = now
        except Exception:  # noqa: BLE001 - a log cut short: keep what was whole
            continue
    return spans


def _attribute(spans, pauses, wall_minus_monotonic_s: float) -> dict:
    """The daemon's overruns (spans on the guest's wall clock) against the witness's pauses (this
    machine's monotonic clock); a 10 ms margin for matching the two clocks."""
    shifted = [(a - wall_minus_monotonic_s, b - wall_minus_monotonic_s, n) for a, b, n in spans]
    return attribute_overruns(shifted, pauses, PERIOD_S, margin_s=0.01)


def run(args) -> int:
    channel = os.environ.get("BOOMD_VCAN_CHANNEL", "vcan0")
    holes = int(os.environ.get("BOOMD_BENCH_VCAN_HOLES", "3"))
    where = _where(channel)
    work_cpu, witness_cpu = other_cpu()
    cases = [("bus clock, lock step", ["--clock", "bus"]),
             ("time scale 1, real time", ["--time-scale", "1", "--max-wall-s", "900"])]
    rows = []
    scratch = REPO / ".cache" / "bench-vcan"  # inside the checkout: the UML guest writes there
    shutil.rmtree(scratch, ignore_errors=True)
    try:
        for i, (name, extra) in enumerate(cases):
            out_dir = scratch / f"case{i}"
            out_dir.mkdir(parents=True)
            load = os.getloadavg()[0]
            witness = None
            if extra[0] == "--time-scale" and witness_cpu is not None:
                offset = time.time() - time.monotonic()
                with PauseWitness(cpu=witness_cpu) as witness:
                    r, host_wall = _demo(where, channel, holes, out_dir, extra, work_cpu)
            else:
                r, host_wall = _demo(where, channel, holes, out_dir, extra, work_cpu)
            s = r["summary"] or {}
            faults = [e for e in r["events"] if e["fault_code"] != "NONE"]
            row = {
                "case": name, "where": "UML, 1 CPU" if where == "uml" else "host", "load": load,
                "holes": s.get("holes", 0), "finished": r["finished"], "aligned_fraction": s.get("aligned_fraction"),
                "wall_s": r["wall_s"], "host_wall_s": host_wall, "simulated_s": r["simulated_s"],
                "speed": r["simulated_s"] / r["wall_s"] if r["wall_s"] else None,
                "overruns": r["daemon"].get("overruns"), "bridge_slips": r["bridge"].get("late_ticks"),
                "slipped_s": r["bridge"].get("slipped_s"), "faults": len(faults),
                "fault_kinds": sorted({e["fault_code"] for e in faults}),
                "eps_current_mm": s.get("eps_current_mm"), "eps_preview_mm": s.get("eps_preview_mm"),
                "mode": r["bridge"].get("mode"),
            }
            if witness is not None:
                row.update(_attribute(overrun_spans(r.get("logs") or []), witness.result, offset))
            rows.append(row)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)

    def f(x, fmt):
        return "-" if x is None else format(x, fmt)

    print("| case | where | load avg | holes | done | aligned | wall s | simulated s | sim/wall | daemon overruns "
          "| bridge slips | slipped s | fault events | faults | ε_current mm | ε_preview mm |")
    print("|---|---|---:|---:|:-:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|")
    for r in rows:
        aligned = None if r["aligned_fraction"] is None else 100 * r["aligned_fraction"]
        print(f"| {r['case']} | {r['where']} | {r['load']:.1f} | {r['holes']} | {'yes' if r['finished'] else 'no'} "
              f"| {f(aligned, '.0f')} % | {r['wall_s']:.1f} | {r['simulated_s']:.1f} | {f(r['speed'], '.2f')}× "
              f"| {f(r['overruns'], 'd')} | {f(r['bridge_slips'], 'd')} | {f(r['slipped_s'], '.1f')} | {r['faults']} "
              f"| {', '.join(r['fault_kinds']) or 'none'} | {f(r['eps_current_mm'], '.3f')} | {f(r['eps_preview_mm'], '.3f')} |")
    witnessed = [r for r in rows if "overruns_in_machine_pauses" in r]
    if witnessed:
        print("\n" + overrun_table(witnessed, PERIOD_S, "at time scale 1")
              + " Overruns from the daemon's MCAP log, matched in wall-clock time.")
    print(f"\nwall s: the demo's own (inside the guest where it ran in UML); the daemon in its own process "
          f"(`boomd run`), the bridge and the panel in `boomd demo`, over socketcan:{channel}.")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0
