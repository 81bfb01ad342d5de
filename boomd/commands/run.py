"""`boomd run`: the daemon. Without --config the packaged default configuration runs.

A SIGTERM or SIGINT at any moment takes the safe path: the handlers are installed before anything
else (before the config is read, the bus opened or systemd told READY=1); a stop before the bus is
open exits 0 without opening it, any later one sends zero rates with enable off and closes the log.
"""

from __future__ import annotations

import os
import signal
import syslog
import threading
from pathlib import Path

from boomd.config import load_config, resolve
from boomd.errors import ValidationError
from boomd.notify import SYSLOG_PRIORITY, log_line

LOGS_DIRECTORY_ENV = "LOGS_DIRECTORY"  # set by systemd's LogsDirectory= (boomd.service)


def add_parser(sub):
    p = sub.add_parser("run", help="run the daemon: 10 Hz control over CAN, limits, faults, MCAP log",
                       description="The daemon: reads the joints' feedback, runs the controller through the limit "
                                   "layer and sends the rates over CAN every cycle, logs to MCAP, notifies systemd. "
                                   "SIGTERM/SIGINT: zero rates with enable off, log closed, exit 0.")
    p.add_argument("--config", help="daemon config YAML (default: the packaged one, see `boomd config show`)")
    p.add_argument("--time-scale", type=float, help="override timing.time_scale (> 1: faster than real time)")
    p.add_argument("--max-cycles", type=int, help="stop after this many cycles (tests, benchmarks)")
    p.add_argument("--log-dir", help="override logging.dir")
    p.add_argument("--no-log", action="store_true", help="do not write the MCAP log")
    p.set_defaults(handler=run)


def install_stop_handlers() -> threading.Event:
    """SIGTERM and SIGINT set the returned event (the daemon stops safely at its next check)."""
    stop = threading.Event()

    def _stop(signum, frame):
        stop.set()
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    return stop


def log_directory(configured: str) -> Path:
    """logging.dir: a relative one lies inside systemd's $LOGS_DIRECTORY (LogsDirectory=) when the
    service manager set it, else in the working directory."""
    path = Path(configured).expanduser()
    logs = os.environ.get(LOGS_DIRECTORY_ENV, "").split(":")[0]
    return path if path.is_absolute() or not logs else Path(logs) / path


def run(args) -> int:
    stop = install_stop_handlers()  # first: from here on a stop takes the safe path
    from boomd.daemon import Daemon

    config = load_config(args.config)
    if args.time_scale is not None:
        if not 0.01 <= args.time_scale <= 1000.0:
            raise ValidationError("--time-scale", f"{args.time_scale:g} is outside 0.01…1000")
        if config.timing["sched_fifo"] and args.time_scale != 1.0:
            raise ValidationError("--time-scale", "must be 1 when timing.sched_fifo is on")
        config.timing["time_scale"] = args.time_scale
    if args.max_cycles is not None and args.max_cycles < 1:
        raise ValidationError("--max-cycles", f"{args.max_cycles} is not a positive number of cycles")
    resolved = resolve(config)
    log_dir = Path(args.log_dir) if args.log_dir else log_directory(config.logging["dir"])
    daemon = Daemon(config, resolved, log_dir=log_dir, enable_log=False if args.no_log else None, stop=stop)
    daemon.on_event = lambda level, text: log_line(SYSLOG_PRIORITY.get(level, syslog.LOG_INFO), text)
    if stop.is_set():
        log_line(syslog.LOG_INFO, "stopped before the bus was opened")
        return 0
    daemon.open()
    where = f", log {daemon.log.path}" if daemon.log is not None else ""
    log_line(syslog.LOG_INFO, f"{daemon.state.name} on {config.bus['interface']}:{config.bus['channel']} at "
             f"{config.timing['rate_hz']:g} Hz (time scale {daemon.clock.scale:g}), controller {config.controller}, "
             f"plan {resolved.plan.name} ({len(resolved.plan)} holes){where}")
    rc = daemon.run(max_cycles=args.max_cycles, install_signals=False)
    log_line(syslog.LOG_INFO, stats_in_words(daemon.stats))
    return rc


def stats_in_words(stats) -> str:
    from boomd.commands.log import drops_in_words

    return (f"stopped after {stats.cycles} cycles, {stats.overruns} overruns, {stats.good_cycles} good; "
            f"dropped frames: {drops_in_words(stats.drops)}")
