"""The operator client: `boomd seek HOLE`, `stop`, `reset`, `estop` send an OperatorCommand frame
on the configured bus; `boomd status` prints the daemon's status frames."""

from __future__ import annotations

import os
import time

from boomd.can import HOLE_NONE, Codec, DaemonState, E2EError, FaultCode, OperatorCommand, open_bus
from boomd.config import load_config
from boomd.errors import BoomdError

REPEATS = 3  # each command frame goes out this often (same counter): the daemon acts once


def add_parser(sub):
    for name, helptext in (("seek", "seek a hole of the plan (index, or id from the plan)"),
                           ("stop", "stop seeking (IDLE)"), ("reset", "reset a fault or an emergency stop"),
                           ("estop", "emergency stop")):
        p = sub.add_parser(name, help=helptext)
        if name == "seek":
            p.add_argument("hole", help="0-based index in the daemon's plan, or a hole id")
        _common(p)
        p.add_argument("--no-wait", action="store_true", help="do not wait for the daemon's status")
        p.set_defaults(handler=command, action=name)
    p = sub.add_parser("status", help="print the daemon's status frames")
    _common(p)
    p.add_argument("--count", type=int, default=1, help="frames to print (0: until interrupted)")
    p.set_defaults(handler=status)


def _common(p):
    p.add_argument("--config", help="daemon config YAML (its bus and plan; default: the packaged one)")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for a status frame")


def _hole_index(spec: str, config) -> int:
    if spec.isdigit():
        return int(spec)
    from boomd.model import load_model
    from boomd.plans import load_plan

    plan = load_plan(config.path(config.plan), load_model(config.path(config.model)))
    for i, hole in enumerate(plan.holes):
        if hole.id == spec:
            return i
    raise BoomdError(f"no hole {spec!r} in plan {plan.name} (give an index 0…{len(plan) - 1} or a hole id)")


def _describe(frame, errors=None) -> str:
    state = DaemonState(frame.state).name if frame.state in DaemonState._value2member_map_ else str(frame.state)
    text = f"{state}"
    if frame.hole_index != HOLE_NONE:
        text += f" hole {frame.hole_index}"
    if frame.fault_code:
        code = FaultCode(frame.fault_code).name if frame.fault_code in FaultCode._value2member_map_ else frame.fault_code
        text += f" fault {code}" + (f" joint {frame.fault_joint}" if frame.fault_joint else "")
    text += f" step {frame.step_count}"
    if errors is not None and errors.collar_error_mm < 1e5:
        text += f" collar {errors.collar_error_mm:.1f} mm toe {errors.toe_error_mm:.1f} mm"
    return text


def _wait_status(bus, codec, timeout: float, count: int = 1, after: float = 0.0):
    """Print status frames (with the latest error frame); returns how many were printed."""
    printed = 0
    errors = None
    end = time.monotonic() + timeout
    while count == 0 or printed < count:
        left = end - time.monotonic()
        if left <= 0:
            break
        msg = bus.recv(timeout=left)
        if msg is None:
            break
        try:
            frame = codec.decode(msg)
        except E2EError:
            continue
        if msg.arbitration_id == codec.ERRORS_ID:
            errors = frame
        elif msg.arbitration_id == codec.STATUS_ID and time.monotonic() >= after:
            print(_describe(frame, errors), flush=True)
            printed += 1
            end = time.monotonic() + timeout
    return printed


def command(args) -> int:
    config = load_config(args.config)
    codec = Codec()
    cmd = {"seek": OperatorCommand.SEEK, "stop": OperatorCommand.STOP, "reset": OperatorCommand.RESET,
           "estop": OperatorCommand.ESTOP}[args.action]
    hole = _hole_index(args.hole, config) if args.action == "seek" else None
    counter = os.urandom(1)[0] & 0xF
    msg = codec.encode_operator(cmd, hole, counter)
    bus = open_bus(config.bus, [{"can_id": codec.STATUS_ID, "can_mask": 0x7FE, "extended": False}])
    try:
        for _ in range(REPEATS):
            bus.send(msg)
            time.sleep(0.01)
        if args.no_wait:
            return 0
        # The first status after the command (one cycle later at most) shows its effect.
        if _wait_status(bus, codec, args.timeout, 1, after=time.monotonic() + 0.15) == 0:
            raise BoomdError(f"sent {args.action}, but no status frame from boomd on "
                             f"{config.bus['interface']}:{config.bus['channel']} within {args.timeout:g} s")
    finally:
        bus.shutdown()
    return 0


def status(args) -> int:
    config = load_config(args.config)
    codec = Codec()
    bus = open_bus(config.bus, [{"can_id": codec.STATUS_ID, "can_mask": 0x7FE, "extended": False}])
    try:
        if _wait_status(bus, codec, args.timeout, args.count) == 0:
            raise BoomdError(f"no status frame from boomd on {config.bus['interface']}:{config.bus['channel']} "
                             f"within {args.timeout:g} s")
    finally:
        bus.shutdown()
    return 0
