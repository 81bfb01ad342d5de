"""`boomd bench log-encoding`: what the MCAP log's encoding costs, by size and by cycle time.

A minute of the cycle benchmark's rig (`boomd.benchmarks.cycle`: the shipped policy seeking holes,
raw frames and transforms on) is logged as the daemon logs it, JSON with JSON schemas. Each topic's
messages are then encoded again, as JSON (what the daemon does) and as MessagePack (a binary
self-describing encoding Foxglove reads too, as the nearest alternative that needs no schema
compiler), timed per message; and the file's bytes compressed in chunks the size the daemon
writes, as MCAP's zstd and lz4 chunk compression would (timed too: that work would fall on the
cycle thread, which finishes chunks). The question is whether another encoding is clearly better.
"""

from __future__ import annotations

import json
import os
import tempfile
import time

import numpy as np

CYCLES = 600


def _log(tmp: str) -> str:
    from boomd.benchmarks.cycle import Feeder, _Seeker, _rig  # noqa: F401 - the cycle bench's rig
    from boomd.clock import ManualClock

    clock = ManualClock()
    daemon, feeder, codec, node_bus, daemon_bus, n_holes = _rig("policy:default", True, clock, tmp)
    seeker = _Seeker(node_bus, codec, n_holes)
    daemon.open()
    try:
        for _ in range(CYCLES):
            feeder.advance(daemon.dt)
            clock.advance(daemon.dt)
            seeker(daemon.step())
    finally:
        path = str(daemon.log.path)
        daemon.shutdown("bench")
        node_bus.shutdown()
        daemon_bus.shutdown()
    return path


def _time_us(fn, items, repeat: int = 3) -> float:
    """Median microseconds per call of fn over items (best of `repeat` passes)."""
    best = None
    for _ in range(repeat):
        t = []
        for x in items:
            t0 = time.perf_counter()
            fn(x)
            t.append(time.perf_counter() - t0)
        m = float(np.median(t))
        best = m if best is None else min(best, m)
    return best * 1e6


def _compressors():
    out = {}
    try:
        import zstandard

        c = zstandard.ZstdCompressor(level=1)
        out["zstd"] = c.compress
    except ImportError:
        pass
    try:
        import lz4.frame

        out["lz4"] = lz4.frame.compress
    except ImportError:
        pass
    return out


def run(args) -> int:
    from boomd.config import load_config
    from boomd.mcaplog import encode_json, read_log

    try:
        import msgpack
    except ImportError:
        msgpack = None
    chunk_bytes = load_config(None).logging["chunk_kb"] * 1024
    with tempfile.TemporaryDirectory() as tmp:
        path = _log(tmp)
        size = os.path.getsize(path)
        contents = read_log(path)
        with open(path, "rb") as fh:
            blob = fh.read()
    by_topic: dict[str, list[dict]] = {}
    for m in contents.messages:
        by_topic.setdefault(m.topic, []).append(m.data)
    rows, json_total, pack_total, json_us_total, pack_us_total = [], 0, 0, 0.0, 0.0
    for topic, msgs in sorted(by_topic.items()):
        per_cycle = len(msgs) / CYCLES
        jb = sum(len(encode_json(m)) for m in msgs)
        ju = _time_us(encode_json, msgs)
        pb = sum(len(msgpack.packb(m)) for m in msgs) if msgpack else None
        pu = _time_us(msgpack.packb, msgs) if msgpack else None
        rows.append((topic, per_cycle, jb / len(msgs), ju, pb / len(msgs) if pb else None, pu))
        json_total += jb
        json_us_total += ju * per_cycle
        if pb is not None:
            pack_total += pb
            pack_us_total += pu * per_cycle
    print(f"log encoding: {CYCLES} cycles of the cycle bench's rig (policy:default, raw frames and transforms), "
          f"one file of {size / 1e6:.2f} MB ({size / CYCLES / 1e3:.1f} kB a cycle, "
          f"{size / CYCLES * 10 * 3600 / 1e9:.2f} GB an hour at 10 Hz)\n")
    print("| topic | messages a cycle | JSON bytes | JSON encode µs | MessagePack bytes | MessagePack encode µs |")
    print("|---|---:|---:|---:|---:|---:|")
    for topic, per_cycle, jb, ju, pb, pu in rows:
        print(f"| {topic} | {per_cycle:.2f} | {jb:.0f} | {ju:.1f} | {'-' if pb is None else f'{pb:.0f}'} | "
              f"{'-' if pu is None else f'{pu:.1f}'} |")
    print(f"| a cycle, all topics | | {json_total / CYCLES:.0f} | {json_us_total:.1f} | "
          f"{pack_total / CYCLES:.0f} | {pack_us_total:.1f} |")
    chunks = [blob[i:i + chunk_bytes] for i in range(0, len(blob), chunk_bytes)]
    print(f"\nchunk compression of the log's bytes in {chunk_bytes // 1024} KiB chunks (logging.chunk_kb):\n")
    print("| compression | size | ratio | µs a chunk | µs a cycle (amortised) | µs the cycle that finishes a chunk |")
    print("|---|---:|---:|---:|---:|---:|")
    print(f"| none (today) | {len(blob) / 1e6:.2f} MB | 1.00 | 0 | 0 | 0 |")
    compression = {}
    for name, fn in _compressors().items():
        out = sum(len(fn(c)) for c in chunks)
        us = _time_us(fn, chunks)
        compression[name] = {"bytes": out, "ratio": len(blob) / out, "us_per_chunk": us}
        print(f"| {name} | {out / 1e6:.2f} MB | {len(blob) / out:.2f} | {us:.0f} | {us * len(chunks) / CYCLES:.1f} | "
              f"{us:.0f} |")
    if getattr(args, "json", None):
        with open(args.json, "w") as fh:
            keys = ("topic", "per_cycle", "json_bytes", "json_us", "msgpack_bytes", "msgpack_us")
            json.dump({"cycles": CYCLES, "file_bytes": size, "chunk_bytes": chunk_bytes,
                       "topics": [dict(zip(keys, r)) for r in rows], "compression": compression}, fh, indent=2)
    return 0

