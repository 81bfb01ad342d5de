"""`boomd log FILE…`: what a daemon log holds, also of a file cut short by a crash."""

from __future__ import annotations

import json
import time
from collections import Counter

import numpy as np

from boomd.errors import BoomdError


def add_parser(sub):
    p = sub.add_parser("log", help="summarise daemon MCAP logs (cycles, states, faults, timing)")
    p.add_argument("files", nargs="+", help="MCAP files of one run, in order")
    p.add_argument("--events", action="store_true", help="also print every foxglove.Log event, with its daemon "
                   "time (s since the daemon started) and UTC time")
    p.add_argument("--json", metavar="OUT", help="write the summary as JSON")
    p.set_defaults(handler=run)


def drops_in_words(drops: dict) -> str:
    """The daemon's drop counters (Stats.drops) as words: `3 bad crc, 1 counter jump` or `none`."""
    told = [f"{n} {key.replace('_', ' ')}" for key, n in drops.items() if n]
    return ", ".join(told) if told else "none"


def _event_times(content) -> list[dict]:
    """The log's events with their daemon time (s, as in the cycle records) and UTC wall time."""
    cycles = [m for m in content.messages if m.topic == "/boomd/cycle"]
    # daemon time t ↔ log time: the log time of a cycle record is the wall time stamp of its t
    offset_ns = cycles[0].log_time_ns - int(round(cycles[0].data["t"] * 1e9)) if cycles else None
    out = []
    for m in content.messages:
        if m.topic != "/boomd/log":
            continue
        t = (m.log_time_ns - offset_ns) / 1e9 if offset_ns is not None else None
        out.append({"t": t, "utc": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(m.log_time_ns / 1e9))
                    + f".{m.log_time_ns // 1_000_000 % 1000:03d}Z", "level": m.data.get("level", 0),
                    "message": m.data.get("message", "")})
    return out


def summarise(paths) -> dict:
    from boomd.mcaplog import read_log

    cycles, events, truncated, meta = [], [], [], {}
    for path in paths:
        try:
            content = read_log(path)
        except OSError as exc:
            raise BoomdError(f"{path}: cannot read: {exc.strerror or exc}") from None
        if not content.messages and not content.metadata:
            raise BoomdError(f"{path}: not an MCAP log of boomd (no records)")
        meta = meta or content.metadata
        cycles += content.topic("/boomd/cycle")
        events += _event_times(content)
        if content.truncated:
            truncated.append(str(path))
    numbers = [c["cycle"] for c in cycles]
    gaps = int(sum(b - a - 1 for a, b in zip(numbers, numbers[1:]) if b > a + 1))
    compute = np.array([c.get("compute_ms", 0.0) for c in cycles[1:]]) if len(cycles) > 1 else np.zeros(1)
    return {
        "files": [str(p) for p in paths], "truncated": truncated, "cycles": len(cycles),
        "first_cycle": numbers[0] if numbers else None, "last_cycle": numbers[-1] if numbers else None,
        "missing_cycles": gaps, "daemon_s": (cycles[-1]["t"] - cycles[0]["t"]) if cycles else 0.0,
        "states": dict(Counter(c["state"] for c in cycles)),
        "overruns": cycles[-1]["overruns"] if cycles else 0,
        "drops": cycles[-1].get("drops", {}) if cycles else {},
        "compute_ms": {"p50": float(np.percentile(compute, 50)), "p99": float(np.percentile(compute, 99)),
                       "max": float(compute.max())},
        "faults": [e["message"] for e in events if e.get("level", 0) >= 4],
        "events": [e["message"] for e in events],
        "timed_events": events,
        "boom_fingerprint": meta.get("boom_model", {}).get("fingerprint"),
        "controller": meta.get("controller", {}).get("name"),
        "policy_sha256": meta.get("policy", {}).get("sha256"),
        "dbc_sha256": meta.get("dbc", {}).get("sha256"),
        "boomd": meta.get("software", {}).get("boomd"),
    }


def run(args) -> int:
    s = summarise(args.files)
    print(f"{len(s['files'])} file(s), {s['cycles']} cycles ({s['first_cycle']}…{s['last_cycle']}, "
          f"{s['missing_cycles']} missing), {s['daemon_s']:.1f} s daemon time"
          + (f"; cut short (crash): {', '.join(s['truncated'])}" if s["truncated"] else ""))
    print(f"boomd {s['boomd']}, boom {s['boom_fingerprint']}, controller {s['controller']}"
          + (f" (policy sha256 {s['policy_sha256'][:16]}…)" if s["policy_sha256"] else "")
          + f", DBC sha256 {str(s['dbc_sha256'])[:16]}…")
    print("states: " + ", ".join(f"{k} {v}" for k, v in s["states"].items()))
    c = s["compute_ms"]
    print(f"compute p50 {c['p50']:.3f} ms, p99 {c['p99']:.3f} ms, max {c['max']:.3f} ms; overruns {s['overruns']}; "
          f"dropped frames: {drops_in_words(s['drops'])}")
    for e in s["timed_events"]:
        if args.events or e["level"] >= 4:
            t = "" if e["t"] is None else f"{e['t']:10.2f} s  "
            print(f"  {t}{e['utc']}  {e['message']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(s, fh, indent=2)
    return 0
