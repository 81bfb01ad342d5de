"""Open the CAN bus from python-can's own arguments (the config's `bus:` mapping).

Any python-can interface works: `socketcan` on the machine, `virtual` in-process for tests,
vcan for CI. On socketcan the codec's ids are installed as kernel receive filters, so a flood of
foreign ids is dropped before it costs the daemon a cycle (elsewhere the codec ignores them).
"""

from __future__ import annotations

import can

from boomd.errors import BoomdError


def open_bus(bus_config: dict, can_filters: list[dict] | None = None) -> can.BusABC:
    """`bus_config`: {interface, channel, [bitrate], [receive_own_messages], [options: {...}]};
    `options` are passed to `can.Bus` unchanged (interface-specific arguments)."""
    kwargs = {k: v for k, v in bus_config.items() if k != "options"}
    kwargs.update(bus_config.get("options") or {})
    # Only where the kernel filters (socketcan): python-can filters other interfaces in software
    # inside recv(), and recv(timeout=0) then returns None at the first rejected frame even with
    # more frames queued, so a reader that drains until None would stop at every foreign frame
    # (a bus flood would starve it of feedback). Foreign ids are ignored by the codec anyway.
    if can_filters is not None and kwargs.get("interface") == "socketcan":
        kwargs.setdefault("can_filters", can_filters)
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise BoomdError(f"bus {bus_config.get('interface')}:{bus_config.get('channel')}: cannot open: {exc}") from None
