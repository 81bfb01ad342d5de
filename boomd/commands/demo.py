"""`boomd demo`: the main job on embedded defaults, hardware-in-the-loop.

The MuJoCo sim bridge plays the boom's eight CAN nodes (valve lag, deadband, gain error, dead
time, encoder quantisation), the real boomd daemon runs the controller through its limit layer
and logs every cycle to MCAP, and the simulated operator panel seeks each hole of the plan in
turn. It prints a live progress line and a per-hole table, and writes the MCAP log, a PNG of
joint trajectories and errors over time and, with --json, a summary with the keys of
`boomd eval` plus the log's path and every state change and fault.

Time: `--time-scale max` (the default) steps bridge and daemon in lock step, deterministic and
as fast as the CPU allows; `--time-scale K` runs both on their own clocks K times faster than
real time (the daemon's own 10 Hz schedule; overruns are counted and reported). With
`--bus` on an interface that crosses processes (socketcan:vcan0, udp_multicast:GROUP) the daemon
runs as its own process, `boomd run`, and the bridge and panel here; lock step then goes over
the bus clock (`--clock bus`, the default there): the bridge publishes simulated time in BusClock
frames and the daemon follows it, so the run equals the one-process lock step.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from boomd.clock import CLOCKS
from boomd.errors import BoomdError

DEFAULT_LOG_DIR = "boomd-demo"
KEEP_RUNS = 3  # the demo's MCAP logs of this many runs stay in the log dir; older ones are removed


def add_parser(sub):
    p = sub.add_parser("demo", help="the main job: bridge + daemon + operator panel on the default plan (HIL)",
                       description="Hardware in the loop: the MuJoCo sim bridge plays the boom's eight CAN nodes, the "
                                   "daemon drives them through its limit layer, and a simulated operator panel seeks "
                                   "every hole of the plan in turn. Prints a per-hole table and writes the MCAP log, "
                                   f"a PNG and (--json) a summary to --log-dir; the logs of the last {KEEP_RUNS} runs "
                                   "are kept there. Needs the `sim` extra.")
    p.add_argument("--plan", help="drill plan YAML (default: the packaged default plan)")
    p.add_argument("--bus", metavar="INTERFACE:CHANNEL", help="python-can bus (default: in-process virtual)")
    p.add_argument("--start", choices=("home", "sequential"), default="sequential",
                   help="each hole from where the last one ended (default), or from home: the operator drives "
                        "the boom home by hand between holes")
    p.add_argument("--time-scale", default="max", metavar="K|max",
                   help="K: bridge and daemon on their own clocks, K× real time; max: lock step (default)")
    p.add_argument("--clock", choices=CLOCKS, help="lock step's clock: bus = the bridge publishes simulated time "
                   "(BusClock frames) and the daemon follows it (timing.clock: bus), the default with a --bus that "
                   "crosses processes; monotonic = each on its own clock (with a --time-scale)")
    p.add_argument("--faults", metavar="FILE", help="fault script YAML for the bridge")
    p.add_argument("--log-dir", default=DEFAULT_LOG_DIR, help="where the MCAP log, the PNG and the JSON go "
                   "(default: %(default)s)")
    p.add_argument("--json", metavar="OUT", help="write the summary as JSON")
    p.add_argument("--controller", help="controller spec (default: the daemon config's, policy:default when shipped)")
    p.add_argument("--config", help="daemon config YAML (default: the packaged one)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="change one daemon config value for this run (repeatable), e.g. output.deadband_compensation=false")
    p.add_argument("--bridge-config", help="bridge YAML (default: the packaged one)")
    p.add_argument("--holes", type=int, metavar="N", help="only the first N holes of the plan")
    p.add_argument("--png", metavar="FILE", help="figure path (default: LOG_DIR/demo.png)")
    p.add_argument("--compare-kinematic", action="store_true",
                   help="also run `boomd eval` (kinematic backend) with the same plan, controller and start, and "
                        "report the HIL / kinematic ratios")
    p.add_argument("--max-wall-s", type=float, metavar="S", help="give up after S seconds of wall time (benchmarks)")
    p.add_argument("--foxglove", nargs="?", const="", metavar="HOST:PORT",
                   help="live view on the Foxglove WebSocket protocol (the `live` extra), on loopback port 8765 "
                        "unless HOST:PORT says otherwise; open foxglove/boomd-layout.json in Foxglove")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(handler=run)


def parse_time_scale(text: str) -> float | None:
    if str(text).lower() in ("max", "lockstep", "lock-step"):
        return None
    try:
        value = float(text)
    except ValueError:
        raise BoomdError(f"--time-scale: expected a number or 'max', got {text!r}") from None
    if not 0.01 <= value <= 1000:
        raise BoomdError(f"--time-scale {value:g} is outside 0.01…1000")
    return value


def default_controller() -> str:
    """The shipped policy when it is there, else the classical resolved-rate controller."""
    try:
        from boomd.policy import resolve_policy_path

        resolve_policy_path("default")
        return "policy:default"
    except (ImportError, BoomdError):
        return "resolved-rate"


def run(args) -> int:
    try:
        from sim_bridge.config import load_bridge_config, parse_bus_spec
        from sim_bridge.faults import load_faults
        from sim_bridge.session import Session
    except ImportError as exc:
        raise BoomdError(f"the demo needs the `sim` extra (pip install -e '.[sim]'): {exc}") from None
    from boomd.config import load_config

    time_scale = parse_time_scale(args.time_scale)
    config = load_config(args.config)
    if args.set:
        from boomd.config import with_settings

        config = with_settings(config, args.set)
    if args.plan:
        config.plan = str(Path(args.plan).resolve())
    if args.controller:
        _check_controller(args.controller, config)
        config.controller = args.controller
    elif args.config is None:
        config.controller = default_controller()
    if args.foxglove is not None:
        _live_view(config, args.foxglove, time_scale)
    bus = parse_bus_spec(args.bus) if args.bus else None
    # On a bus that crosses processes the daemon runs as its own process (`boomd run`), exactly as
    # on the machine; python-can's virtual bus keeps everything in this one.
    daemon_process = bus is not None and bus["interface"] != "virtual"
    clock = args.clock or ("bus" if daemon_process and time_scale is None else "monotonic")
    if clock == "bus" and time_scale is not None:
        raise BoomdError(f"--clock bus is lock step: leave out --time-scale {args.time_scale} (or say max)")
    if daemon_process and time_scale is None and clock == "monotonic":
        time_scale = 10.0  # lock step on monotonic clocks needs the daemon in this process
    bridge_config = load_bridge_config(args.bridge_config)
    faults = load_faults(args.faults) if args.faults else []
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    from boomd.mcaplog import prune_logs

    prune_logs(log_dir, keep_runs=KEEP_RUNS - 1)  # with this run's: the last KEEP_RUNS
    config.logging["dir"] = str(log_dir)
    config.systemd["notify"] = False

    holder: dict = {}
    show = not args.quiet and sys.stderr.isatty()

    def progress(session):
        now = time.monotonic()
        if now - holder.get("last", 0.0) < 0.2:
            return
        holder["last"] = now
        if show:
            sys.stderr.write("\r" + session.status_line()[:160] + "\033[K")
            sys.stderr.flush()
        elif not args.quiet and now - holder.get("printed", 0.0) >= 10.0:
            holder["printed"] = now
            print(session.status_line(), file=sys.stderr, flush=True)

    if args.holes is not None and args.holes < 1:
        raise BoomdError(f"--holes {args.holes}: expected at least 1")
    session = Session(config, bridge_config, faults=faults, time_scale=time_scale, bus=bus, log_dir=log_dir,
                      max_holes=args.holes, progress=progress, daemon_process=daemon_process,
                      max_wall_s=args.max_wall_s, clock=clock)
    plan = session.plan
    n = len(session.hole_indices)
    if args.start == "home":
        session.panel.prepare = session.bridge.drive_home
    mode = ("lock step" + (" on the bus clock" if clock == "bus" else "")) if time_scale is None else f"time scale {time_scale:g}"
    print(f"boomd demo: {n} holes of {plan.name}, controller {session.controller_info['name']}, "
          f"{mode} ({session.mode}), bus {session.bridge.config.bus['interface']}:{session.bridge.config.bus.get('channel')}"
          + (f", {len(faults)} scripted faults" if faults else ""), file=sys.stderr, flush=True)
    result = session.run()
    if show:
        sys.stderr.write("\n")
    return finish(args, session, result, log_dir, time_scale, rate_hz=config.timing["rate_hz"])


def finish(args, session, result, log_dir: Path, time_scale, rate_hz: float | None = None) -> int:
    from sim_bridge import hil

    tol = session.tol_mm
    plan = session.plan
    # True errors: the simulated boom's posture through the simulated boom's model.
    results, extras = hil.hole_results(session.bridge.model, plan, session.panel.visits, session.bridge.cycles, tol,
                                       precision_mm=session.precision_mm)
    controller = session.controller_info
    decision_ms = _decision_ms(result.log_paths)
    report = hil.report(results, extras, decision_ms, plan, controller, args.start, tol)
    report.update({
        "log": result.log_paths[0] if result.log_paths else None,
        "logs": result.log_paths,
        "events": [e.to_dict() for e in result.events],
        "time_scale": "max (lock step)" if time_scale is None else time_scale,
        "wall_s": round(result.wall_s, 2),
        "simulated_s": round(result.simulated_s, 2),
        "finished": result.finished,
        "daemon": result.daemon,
        "bridge": result.bridge,
        "boom_fingerprint": session.model.fingerprint,
    })
    png = Path(args.png) if args.png else log_dir / "demo.png"
    try:
        hil.plot(png, session.model, plan, session.panel.visits, session.bridge.cycles,
                 [(e.t, f"fault {e.reason}") for e in result.events if e.fault_code != "NONE"])
        report["png"] = str(png)
    except ImportError:
        report["png"] = None
        print("boomd demo: matplotlib is not installed: no figure", file=sys.stderr)
    if getattr(args, "compare_kinematic", False) and report["summary"] is not None:
        report["kinematic"] = _kinematic(session, args.start)
        report["ratio_to_kinematic"] = hil.ratios(report["summary"], report["kinematic"]["summary"])
    print(hil.format_table(report))
    cycle = f" of {1000.0 / rate_hz:g} ms" if rate_hz else ""
    print(f"units: collar and toe errors in mm (the simulated boom's true error when the hole ended); steps in daemon "
          f"cycles{cycle}; seconds of simulated time")
    faults = [e for e in result.events if e.fault_code != "NONE"]
    d = result.daemon
    print(f"run: {result.simulated_s:.1f} s simulated in {result.wall_s:.1f} s wall; daemon {d['cycles']} cycles, "
          f"{d['overruns']} overruns; bridge slips {result.bridge['late_ticks']}; {len(faults)} fault events")
    for e in result.events:
        if e.fault_code != "NONE" or e.source != "daemon":
            print(f"  [{e.t:8.2f} s] {e.state:<8} {e.fault_code:<24} {e.reason}")
    print(f"log: {report['log']}" + (f"\nfigure: {report['png']}" if report.get("png") else ""))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2, default=str))
        print(f"wrote {args.json}", file=sys.stderr)
    session.report = report
    if result.bridge.get("time_scale_mismatch"):
        print(f"boomd demo: error: {result.bridge['time_scale_mismatch']}", file=sys.stderr)
        return 2
    return 0 if result.finished else 1


def _live_view(config, address: str, time_scale) -> None:
    """--foxglove: the daemon config's live view on (also in a daemon run as its own process)."""
    from boomd.live import _sdk, parse_address

    _sdk()  # the `live` extra is there, or one line saying so
    host, port = parse_address(address)
    config.foxglove.update(enabled=True, host=host, port=port)
    config.raw["foxglove"] = dict(config.foxglove)
    pace = " (lock step runs as fast as the CPU: --time-scale 1 to watch in real time)" if time_scale is None else ""
    print(f"boomd demo: Foxglove live view on ws://{host}:{port}{pace}", file=sys.stderr, flush=True)


def _check_controller(spec: str, config) -> None:
    """--controller is checked on its own, so that an unknown name blames the argument, not the config."""
    from boomd.controllers import make_controller
    from boomd.errors import ValidationError
    from boomd.model import load_model

    try:
        make_controller(spec, load_model(config.path(config.model)))
    except BoomdError as exc:
        raise ValidationError("--controller", str(exc)) from None
    except (OSError, ValueError, KeyError) as exc:
        raise ValidationError("--controller", f"cannot load {spec!r}: {exc}") from None


def _kinematic(session, start: str) -> dict:
    """`boomd eval` on the same holes, controller and start, kinematic backend (the paper's MDP)."""
    from boomd.controllers import make_controller
    from boomd.evaluate import evaluate
    from boomd.plans import Plan

    plan = Plan(session.plan.name, tuple(session.plan.holes[i] for i in session.hole_indices), session.plan.source)
    controller = make_controller(session.controller_spec, session.model)
    return evaluate(session.model, plan, controller, start, "kinematic", progress=False)


def _decision_ms(paths) -> float:
    """Mean controller+limits compute time per cycle from the daemon's log (compute_ms)."""
    from sim_bridge.session import cycle_records

    values = []
    for path in paths:
        values += [r["compute_ms"] for r in cycle_records(path) if r.get("state") == "SEEKING" and "compute_ms" in r]
    return float(sum(values) / len(values)) if values else float("nan")
