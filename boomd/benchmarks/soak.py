"""`boomd bench soak`: one hour of simulated time over repeated plans, in lock step (issue 11,
item 6c).

The HIL session (sim_bridge.session, lock step) seeks the default plan's holes in turn, the plan
again and again, for SOAK_S simulated seconds, with the daemon's MCAP log on as on the machine
(raw frames, transforms) and a small `logging.rotate_mb` so that the log rotates several times
in the hour. Sampled every SAMPLE_S simulated seconds: the process's resident memory (RSS:
daemon, bridge and panel share the process; the bridge's per-cycle record is off, so the
harness keeps no per-cycle list) and the log's files and bytes. Afterwards every cycle record of
every file is read back: the cycle numbers run without a hole across the rotations and no two
consecutive records lie more than one period apart (log gaps: none expected).

Prints the table, writes the RSS figure (`--png`, default beside `--json`) and the JSON.
`BOOMD_BENCH_SOAK_S` shortens the run (a check of the bench, not a soak).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

SOAK_S = 3600.0
SAMPLE_S = 300.0
ROTATE_MB = 48.0  # an hour of this log is a few hundred MB: several rotations


def rss_mb() -> float:
    """Resident set size of this process (Linux /proc), MB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def log_gaps(paths: list[str], dt: float) -> dict:
    """Cycle records of all files in order: missing cycle numbers and time steps over 1.5 periods."""
    from sim_bridge.session import cycle_records

    records = []
    for p in paths:
        records += cycle_records(p)
    records.sort(key=lambda r: r["cycle"])
    cycles = [r["cycle"] for r in records]
    missing = sum(b - a - 1 for a, b in zip(cycles, cycles[1:]) if b - a > 1)
    dups = sum(1 for a, b in zip(cycles, cycles[1:]) if b == a)
    late = [round(b["t"] - a["t"], 3) for a, b in zip(records, records[1:]) if b["t"] - a["t"] > 1.5 * dt]
    return {"records": len(records), "first_cycle": cycles[0] if cycles else None, "last_cycle": cycles[-1] if cycles else None,
            "missing_cycles": missing, "duplicate_cycles": dups, "steps_over_1_5_periods": len(late),
            "largest_step_s": max((round(b["t"] - a["t"], 3) for a, b in zip(records, records[1:])), default=None)}


def run_soak(seconds: float = SOAK_S, log_dir: Path | None = None, sample_s: float = SAMPLE_S,
             rotate_mb: float = ROTATE_MB) -> dict:
    from boomd.config import load_config, resolve
    from sim_bridge.config import load_bridge_config
    from sim_bridge.session import Session

    cfg = load_config()
    cfg.controller = "resolved-rate"
    cfg.systemd["notify"] = False
    cfg.logging["enabled"] = True
    cfg.logging["rotate_mb"] = rotate_mb
    cfg.logging["keep_mb"] = 0.0  # keep every file of the hour (retention is not under test here)
    cfg.logging["keep_days"] = 0.0
    plan_len = len(resolve(cfg).plan)
    repeats = int(seconds // 600) + 2  # a plan takes ~14 simulated minutes: more plans than the hour needs
    indices = list(range(plan_len)) * repeats
    session = Session(cfg, load_bridge_config(), time_scale=None, log_dir=log_dir, hole_indices=indices,
                      max_simulated_s=seconds)
    session.bridge.record = False  # the harness's own per-cycle list would grow with the run
    samples = []
    state = {"next": 0.0}

    def progress(s):
        t = s.bridge.t
        if t + 1e-9 >= state["next"]:
            state["next"] += sample_s
            files = sorted(Path(s.log_dir).glob("*.mcap"))
            samples.append({"t_s": round(t, 1), "rss_mb": round(rss_mb(), 1), "log_files": len(files),
                            "log_mb": round(sum(f.stat().st_size for f in files) / 1e6, 1),
                            "cycles": s.daemon.stats.cycles,
                            "holes_done": sum(1 for v in s.panel.visits if v.end_s is not None),
                            "wall_s": round(time.monotonic() - state["wall0"], 1)})

    session.progress = progress
    state["wall0"] = time.monotonic()
    result = session.run()
    wall = time.monotonic() - state["wall0"]
    files = sorted(Path(session.log_dir).glob("*.mcap"))
    if samples and samples[-1]["cycles"] == session.daemon.stats.cycles:
        samples.pop()  # the last cycle's sample: replaced by the one after the shutdown
    samples.append({"t_s": round(result.simulated_s, 1), "rss_mb": round(rss_mb(), 1), "log_files": len(files),
                    "log_mb": round(sum(f.stat().st_size for f in files) / 1e6, 1), "cycles": session.daemon.stats.cycles,
                    "holes_done": sum(1 for v in session.panel.visits if v.end_s is not None), "wall_s": round(wall, 1)})
    gaps = log_gaps([str(f) for f in files], session.daemon.dt)
    visits = session.panel.visits
    faults = sorted({e.fault_code for e in result.events if e.source == "daemon" and e.fault_code != "NONE"})
    return {"simulated_s": result.simulated_s, "wall_s": wall, "samples": samples, "log_files": len(files),
            "rotations": max(len(files) - 1, 0), "log_mb": samples[-1]["log_mb"], "gaps": gaps,
            "holes_visited": len(visits), "holes_aligned": sum(v.aligned for v in visits),
            "plans_completed": sum(v.aligned or v.gave_up or v.end_s is not None for v in visits) // plan_len,
            "plan_holes": plan_len, "fault_codes": faults, "cycles": session.daemon.stats.cycles,
            "rss_growth_mb": round(samples[-1]["rss_mb"] - samples[1]["rss_mb"], 1) if len(samples) > 2 else None,
            "rotate_mb": rotate_mb}


def plot(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [s["t_s"] / 60.0 for s in r["samples"]]
    fig, ax = plt.subplots(figsize=(5.0, 2.6), dpi=100)
    ax.plot(t, [s["rss_mb"] for s in r["samples"]], marker="o", ms=3)
    ax.set_xlabel("simulated time (min)")
    ax.set_ylabel("RSS (MB)")
    ax.set_title("boomd bench soak: daemon + bridge process, lock step", fontsize=9)
    ax.set_ylim(0, 1.15 * max(s["rss_mb"] for s in r["samples"]))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(args) -> int:
    from boomd.benchmarks.faults import _commit

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    seconds = float(os.environ.get("BOOMD_BENCH_SOAK_S", SOAK_S))
    with tempfile.TemporaryDirectory(prefix="boomd-bench-soak-") as tmp:
        r = run_soak(seconds, Path(tmp), sample_s=min(SAMPLE_S, seconds / 6))
    commit = _commit()
    g = r["gaps"]
    print(f"Soak: {r['simulated_s'] / 60:.1f} simulated minutes in lock step ({r['wall_s']:.0f} s wall), resolved-rate "
          f"over the default plan ({r['plan_holes']} holes) again and again, the daemon's log on (raw frames, "
          f"rotate_mb {r['rotate_mb']:g}); commit {commit}.\n")
    print("| simulated min | RSS MB | log files | log MB | daemon cycles | holes done | wall s |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for s in r["samples"]:
        print(f"| {s['t_s'] / 60:.1f} | {s['rss_mb']:.1f} | {s['log_files']} | {s['log_mb']:.1f} | {s['cycles']} "
              f"| {s['holes_done']} | {s['wall_s']:.0f} |")
    print(f"\nRSS from the first sample after start to the end: {r['rss_growth_mb']:+.1f} MB. "
          f"Log: {r['log_files']} files ({r['rotations']} rotations), {r['log_mb']:.0f} MB; {g['records']} cycle records "
          f"(cycles {g['first_cycle']}…{g['last_cycle']}), {g['missing_cycles']} missing, {g['duplicate_cycles']} "
          f"duplicated, {g['steps_over_1_5_periods']} steps over 1.5 periods (largest {g['largest_step_s']} s). "
          f"Holes: {r['holes_aligned']} aligned of {r['holes_visited']} visited ({r['plans_completed']} whole plans); faults: "
          f"{', '.join(r['fault_codes']) or 'none'}.")
    ok = (g["missing_cycles"] == 0 and g["steps_over_1_5_periods"] == 0 and r["rotations"] >= 1
          and g["records"] == r["cycles"])
    print(f"\nlog gaps: {'none' if g['missing_cycles'] == 0 and g['steps_over_1_5_periods'] == 0 else 'SOME'}; "
          f"rotation: {'yes' if r['rotations'] else 'NO'}; every cycle in the log: {'yes' if g['records'] == r['cycles'] else 'NO'}")
    png = Path(getattr(args, "png", None) or (Path(args.json).with_suffix(".png") if args.json else "soak-rss.png"))
    plot(r, png)
    print(f"\nRSS figure: {png.name}")
    if args.json:
        Path(args.json).write_text(json.dumps(r | {"commit": commit}, indent=2))
    return 0 if ok else 1
