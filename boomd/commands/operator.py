"""The operator client: `boomd seek HOLE`, `stop`, `reset`, `estop` send an OperatorCommand frame
on the configured bus; `boomd status` prints the daemon's status frames."""

from __future__ import annotations

import argparse
import math
import os
import time

from boomd.can import HOLE_NONE, Codec, DaemonState, E2EError, FaultCode, OperatorCommand, open_bus, value_name
from boomd.config import load_config
from boomd.errors import BoomdError
from boomd.validate import cut, shown

REPEATS = 3  # each command frame goes out this often (same counter): the daemon acts once


def add_parser(sub):
    for name, helptext in (("seek", "seek a hole of the plan, by its id (or by position with --index)"),
                           ("stop", "stop seeking (IDLE)"), ("reset", "reset a fault or an emergency stop"),
                           ("estop", "emergency stop")):
        p = sub.add_parser(name, help=helptext)
        if name == "seek":
            which = p.add_mutually_exclusive_group(required=True)
            which.add_argument("hole", nargs="?", help="a hole id of the daemon's plan (ids are text: `seek 2` is hole \"2\")")
            which.add_argument("--index", type=int, metavar="N", help="the hole at 0-based position N of the plan instead")
        _common(p)
        p.add_argument("--no-wait", action="store_true", help="do not wait for the daemon's status")
        p.set_defaults(handler=command, action=name)
    p = sub.add_parser("status", help="print the daemon's status frames")
    _common(p)
    p.add_argument("--count", type=_count, default=1, help="frames to print (0: until interrupted)")
    p.set_defaults(handler=status)


def _common(p):
    p.add_argument("--config", help="daemon config YAML (its bus and plan; default: the packaged one)")
    p.add_argument("--timeout", type=_seconds, default=2.0, help="seconds to wait for a status frame")


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {shown(text)}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a count ≥ 0, got {shown(text)}")
    return value


def _hole_index(hole_id: str | None, index: int | None, config) -> int:
    """The plan position to send: of the hole with this id, or `index` itself when in range.
    An id is only ever matched as an id (a plan's ids may be digits in any order)."""
    from boomd.model import load_model
    from boomd.plans import load_plan

    plan = load_plan(config.path(config.plan), load_model(config.path(config.model)))
    if index is not None:
        if not 0 <= index < len(plan):
            raise BoomdError(f"--index {shown(index)} is outside plan {plan.name} (0…{len(plan) - 1})")
        return index
    for i, hole in enumerate(plan.holes):
        if hole.id == hole_id:
            return i
    raise BoomdError(f"no hole {shown(hole_id)} in plan {plan.name} (ids: {cut(', '.join(h.id for h in plan.holes))}; "
                     f"--index N picks by position)")


def _describe(frame, errors=None) -> str:
    state = value_name(DaemonState, frame.state)
    text = f"{state}"
    if frame.hole_index != HOLE_NONE:
        text += f" hole {frame.hole_index}"
    if frame.fault_code:
        code = value_name(FaultCode, frame.fault_code)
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


def _no_status(config, timeout: float, head: str) -> str:
    """The timeout's message; on python-can's `virtual` bus also why: it exists inside one process,
    so a daemon in another (`boomd run`, the systemd unit) can never be heard from here."""
    text = f"{head} status frame from boomd on {config.bus['interface']}:{config.bus['channel']} within {timeout:g} s"
    if config.bus["interface"] == "virtual":
        text += (f" — {config.source}: bus.interface is virtual, python-can's in-process bus, which no other process "
                 "shares; give this command and the daemon a bus that crosses processes (socketcan can0 or vcan0, "
                 "or udp_multicast) in the config both read")
    return text


def command(args) -> int:
    config = load_config(args.config)
    codec = Codec()
    cmd = {"seek": OperatorCommand.SEEK, "stop": OperatorCommand.STOP, "reset": OperatorCommand.RESET,
           "estop": OperatorCommand.ESTOP}[args.action]
    hole = _hole_index(args.hole, args.index, config) if args.action == "seek" else None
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
            raise BoomdError(_no_status(config, args.timeout, f"sent {args.action}, but no"))
    finally:
        bus.shutdown()
    return 0


def status(args) -> int:
    config = load_config(args.config)
    codec = Codec()
    bus = open_bus(config.bus, [{"can_id": codec.STATUS_ID, "can_mask": 0x7FE, "extended": False}])
    try:
        if _wait_status(bus, codec, args.timeout, args.count) == 0:
            raise BoomdError(_no_status(config, args.timeout, "no"))
    finally:
        bus.shutdown()
    return 0
