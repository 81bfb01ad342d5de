"""`boomd replay LOG.mcap | DIR`: what a daemon run did, from its log (also a file cut short by a
crash): the summary, `--export` of its CAN traffic, `--to-bus` to play it back, `--rerun` of a
controller on the logged feedback. The work is in boomd.replay."""

from __future__ import annotations

import json
import sys

from boomd.errors import BoomdError


def add_parser(sub):
    p = sub.add_parser("replay", help="a daemon log read back: summary, CAN export, playback to a bus, controller re-run")
    p.add_argument("logs", nargs="+", metavar="LOG", help="an MCAP file, or a folder of one run's rotated files")
    p.add_argument("--json", metavar="OUT", help="write the summary (and the re-run's figures) as JSON")
    p.add_argument("--export", metavar="FILE", help="write /can/rx and /can/tx as FILE.asc|.blf|.log|.csv (python-can)")
    p.add_argument("--to-bus", metavar="INTERFACE:CHANNEL", help="send the logged CAN traffic on this python-can bus, "
                   "with its original timing (by default only the nodes' feedback frames)")
    p.add_argument("--speed", type=float, default=1.0, metavar="K", help="--to-bus K times faster (default 1)")
    p.add_argument("--ids", metavar="ID,…", help="--to-bus only these frame ids (hex, e.g. 0x181,0x182)")
    p.add_argument("--send-commands", action="store_true", help="--to-bus also the daemon's rate commands and the "
                   "operator's commands: on a real bus these MOVE A BOOM")
    p.add_argument("--rerun", action="store_true", help="run a controller cycle by cycle on the logged feedback and "
                   "report its divergence from the logged request and sent rates")
    p.add_argument("--controller", metavar="NAME", help="--rerun this controller (default: the logged one)")
    p.add_argument("--foxglove", nargs="?", const="", metavar="HOST:PORT", help="play every message to a Foxglove "
                   "client over the WebSocket protocol (the `live` extra; loopback port 8765 unless HOST:PORT says "
                   "otherwise) once one subscribes, with the logged timing (--speed K: K times faster)")
    p.set_defaults(handler=run)


def _ids(text: str) -> list[int]:
    try:
        return [int(x, 16) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BoomdError(f"--ids {text!r}: expected hex frame ids separated by commas, e.g. 0x181,0x182") from None


def run(args) -> int:
    from boomd import replay

    if args.export:
        replay.export_format(args.export)  # a bad suffix is refused before any work
    ids = _ids(args.ids) if args.ids else None
    log = replay.load_run(args.logs)
    frames = replay.playback_frames(log, ids, args.send_commands) if args.to_bus else None
    summary = replay.summarize(log)
    print(replay.format_summary(summary))
    if args.export:
        n = replay.export_can(log, args.export)
        print(f"exported {n} frames (/can/rx, /can/tx) to {args.export}")
    if args.rerun:
        summary["rerun"] = replay.rerun(log, args.controller)
        print()
        print(replay.format_rerun(summary["rerun"]))
    if args.to_bus:
        to_bus(frames, args)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(summary, fh, indent=2)
    if args.foxglove is not None:
        from boomd.live import parse_address, play_log

        host, port = parse_address(args.foxglove)
        n = play_log(replay.log_paths(args.logs), host, port, args.speed)
        print(f"played {n} messages to ws://{host}:{port}")
    return 0


def to_bus(frames, args) -> None:
    from boomd import replay
    from boomd.can import open_bus
    from boomd.clock import ScaledClock
    from sim_bridge.config import parse_bus_spec

    if args.send_commands:
        print("boomd replay: WARNING: sending rate and operator commands: on a bus with a boom on it, the boom MOVES",
              file=sys.stderr, flush=True)
    bus = open_bus(parse_bus_spec(args.to_bus))
    span = (frames[-1].timestamp - frames[0].timestamp) / args.speed if frames else 0.0
    print(f"sending {len(frames)} frames on {args.to_bus} over {span:.1f} s", file=sys.stderr, flush=True)
    try:
        times = replay.play(frames, bus, ScaledClock(1.0), args.speed)
    finally:
        bus.shutdown()
    if times:
        import numpy as np

        late_ms = (np.array([s for _, s in times]) - np.array([d for d, _ in times])) * 1000.0
        print(f"sent {len(times)} frames; lateness p50 {np.percentile(late_ms, 50):.3f} ms, p99 "
              f"{np.percentile(late_ms, 99):.3f} ms, max {late_ms.max():.3f} ms")
