"""`boomd run`: the daemon (SPEC §7). Without --config the packaged default configuration runs."""

from __future__ import annotations

import sys

from boomd.config import load_config, resolve
from boomd.errors import ValidationError


def add_parser(sub):
    p = sub.add_parser("run", help="run the daemon: 10 Hz control over CAN, limits, faults, MCAP log")
    p.add_argument("--config", help="daemon config YAML (default: the packaged one, see `boomd config show`)")
    p.add_argument("--time-scale", type=float, help="override timing.time_scale (> 1: faster than real time)")
    p.add_argument("--max-cycles", type=int, help="stop after this many cycles (tests, benchmarks)")
    p.add_argument("--log-dir", help="override logging.dir")
    p.add_argument("--no-log", action="store_true", help="do not write the MCAP log")
    p.set_defaults(handler=run)


def run(args) -> int:
    from boomd.daemon import Daemon

    config = load_config(args.config)
    if args.time_scale is not None:
        if not 0.01 <= args.time_scale <= 1000.0:
            raise ValidationError("--time-scale", f"{args.time_scale:g} is outside 0.01…1000")
        if config.timing["sched_fifo"] and args.time_scale != 1.0:
            raise ValidationError("--time-scale", "must be 1 when timing.sched_fifo is on")
        config.timing["time_scale"] = args.time_scale
    resolved = resolve(config)
    daemon = Daemon(config, resolved, log_dir=args.log_dir, enable_log=False if args.no_log else None)
    daemon.open()
    where = f", log {daemon.log.path}" if daemon.log is not None else ""
    print(f"boomd: {daemon.state.name} on {config.bus['interface']}:{config.bus['channel']} at "
          f"{config.timing['rate_hz']:g} Hz (time scale {daemon.clock.scale:g}), controller {config.controller}, "
          f"plan {resolved.plan.name} ({len(resolved.plan)} holes){where}", file=sys.stderr, flush=True)
    rc = daemon.run(max_cycles=args.max_cycles)
    s = daemon.stats
    print(f"boomd: stopped after {s.cycles} cycles ({s.overruns} overruns), drops {s.drops}", file=sys.stderr)
    return rc
