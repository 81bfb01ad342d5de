"""`boomd sim`: the MuJoCo sim bridge as its own process, the boom's eight CAN nodes on any
python-can bus (socketcan, vcan, udp_multicast, …), optionally with the operator panel seeking
each hole of a plan. The daemon runs elsewhere with the same --time-scale, or, with `--clock bus`,
on `timing.clock: bus`: the bridge then publishes simulated time (BusClock frames) and advances
only when the daemon's frames of each cycle have arrived (start the daemon first: it should hear
the first feedback).

python-can's `virtual` bus only connects buses of one process: across processes use vcan
(`--bus socketcan:vcan0`) or `udp_multicast`; `boomd demo` runs everything in one process.
"""

from __future__ import annotations

import signal
import sys
import threading

from boomd.clock import CLOCKS
from boomd.errors import BoomdError


def add_parser(sub):
    p = sub.add_parser("sim", help="the sim bridge: the boom's CAN nodes on a bus (MuJoCo)",
                       description="The MuJoCo sim bridge as its own process: the boom's eight CAN joint nodes on any "
                                   "python-can bus that crosses processes (socketcan:vcan0, udp_multicast:GROUP); the "
                                   "daemon runs elsewhere on the same --time-scale. Needs the `sim` extra.")
    p.add_argument("--config", help="bridge YAML (default: the packaged sim_bridge/data/bridge.yaml)")
    p.add_argument("--bus", metavar="INTERFACE:CHANNEL", help="python-can bus, e.g. socketcan:vcan0 (default: the config's)")
    p.add_argument("--time-scale", type=float, metavar="K", help="simulated seconds per wall second (the daemon's must match)")
    p.add_argument("--clock", choices=CLOCKS, default="monotonic",
                   help="monotonic: scaled real time (default); bus: lock step with a daemon on timing.clock: bus")
    p.add_argument("--faults", metavar="FILE", help="fault script YAML (sim_bridge/faults.py describes the format)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S simulated seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--panel", action="store_true", help="also be the operator panel: seek each hole of --plan in turn")
    p.add_argument("--plan", help="drill plan for --panel (default: the packaged plan); must be the daemon's plan")
    p.add_argument("--holes", type=int, metavar="N", help="--panel seeks only the first N holes")
    p.add_argument("--max-resets", type=int, default=3, metavar="N",
                   help="--panel resets a FAULT at most N times per hole, then moves on (default: %(default)s)")
    p.add_argument("--check", action="store_true", help="validate the config and fault script, print them, exit")
    p.set_defaults(handler=run)


def run(args) -> int:
    try:
        from sim_bridge.config import load_bridge_config, parse_bus_spec
        from sim_bridge.faults import load_faults
    except ImportError as exc:  # the simulator is the optional extra `sim`
        raise BoomdError(f"the sim bridge needs the `sim` extra (pip install -e '.[sim]'): {exc}") from None
    config = load_bridge_config(args.config)
    if args.bus:
        config = config.with_overrides(bus=parse_bus_spec(args.bus))
    if args.time_scale is not None:
        if not 0.01 <= args.time_scale <= 1000:
            raise BoomdError(f"--time-scale {args.time_scale:g} is outside 0.01…1000")
        config = config.with_overrides(time_scale=args.time_scale)
    if args.clock == "bus" and args.time_scale is not None:
        raise BoomdError(f"--clock bus is lock step: leave out --time-scale {args.time_scale:g}")
    if args.duration is not None and not args.duration > 0:
        raise BoomdError(f"--duration {args.duration:g}: expected a positive number of simulated seconds")
    faults = load_faults(args.faults) if args.faults else []
    if args.check:
        print(f"bridge config {config.source}: physics {config.physics_hz:g} Hz, time scale {config.time_scale:g}, bus {config.bus}")
        for f in faults:
            print(f"  fault: {f.describe()}")
        return 0
    from sim_bridge.bridge import Bridge

    bridge = Bridge(config, faults=faults)
    panel = None
    if args.panel:
        from boomd.model import load_model
        from boomd.plans import load_plan
        from sim_bridge.operator_panel import OperatorPanel

        plan = load_plan(args.plan, load_model(config.boom))
        holes = plan.holes[: args.holes] if args.holes else plan.holes
        panel = OperatorPanel(bridge.codec, None, [h.id for h in holes],
                              on_event=lambda t, text: print(f"[{t:8.2f} s] {text}", flush=True),
                              max_resets=args.max_resets).host(bridge)
        bridge.after_tick.append(panel.poll)
    stop = threading.Event()

    def _stop(signum, frame):
        stop.set()
    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    bridge.on_event = lambda t, text: print(f"[{t:8.2f} s] {text}", flush=True)
    pace = "lock step on the bus clock" if args.clock == "bus" else f"time scale {config.time_scale:g}"
    print(f"boomd sim: 8 joint nodes on {config.bus.get('interface')}:{config.bus.get('channel')}, "
          f"{pace}, {len(faults)} scripted faults", flush=True)
    if panel is not None:
        bridge.after_tick.append(lambda t: stop.set() if panel.finished else None)
    try:
        if args.clock == "bus":
            bridge.run_on_bus_clock(duration_s=args.duration, stop=stop)
        else:
            bridge.run(duration_s=args.duration, stop=stop)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        bridge.close()
    summary = bridge.summary()
    print("boomd sim: " + ", ".join(f"{k} {v}" for k, v in summary.items() if k != "gain"))
    if panel is not None:
        for v in panel.visits:
            state = "aligned" if v.aligned else "not aligned"
            faults = f", faults {', '.join(v.faults)}" if v.faults else ""
            print(f"  hole {v.id}: {state}, steps {v.steps}, {v.seconds or 0:.1f} s{faults}")
    if bridge.mismatch:
        print(f"boomd sim: error: {bridge.mismatch}", file=sys.stderr)
        return 2
    return 0
