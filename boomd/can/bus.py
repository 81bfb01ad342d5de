"""Open the CAN bus from python-can's own arguments (the config's `bus:` mapping).

Any python-can interface works: `socketcan` on the machine, `virtual` in-process for tests,
vcan for CI. On socketcan the codec's ids are installed as kernel receive filters, so a flood of
foreign ids is dropped before it costs the daemon a cycle (elsewhere the codec ignores them).

python-can's `udp_multicast` binds its port on every interface and joins the group on the
default one: anyone on the network could send rate commands or feedback. boomd keeps it on the
loopback (this machine's processes only) unless `multicast_interfaces: all` says otherwise.
"""

from __future__ import annotations

import socket
import struct

import can

from boomd.errors import BoomdError

MULTICAST_INTERFACES = ("loopback", "all")  # `bus.multicast_interfaces`; the first is the default
_LOOPBACK = "127.0.0.1"
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # Linux: only the groups this socket joined
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def open_bus(bus_config: dict, can_filters: list[dict] | None = None) -> can.BusABC:
    """`bus_config`: {interface, channel, [bitrate], [receive_own_messages], [multicast_interfaces],
    [options: {...}]}; `options` are passed to `can.Bus` unchanged (interface-specific arguments)."""
    kwargs = {k: v for k, v in bus_config.items() if k not in ("options", "multicast_interfaces")}
    kwargs.update(bus_config.get("options") or {})
    scope = bus_config.get("multicast_interfaces", MULTICAST_INTERFACES[0])
    where = f"bus {bus_config.get('interface')}:{bus_config.get('channel')}"
    if scope not in MULTICAST_INTERFACES:
        raise BoomdError(f"{where}: multicast_interfaces {scope!r} is not one of {', '.join(MULTICAST_INTERFACES)}")
    loopback = kwargs.get("interface") == "udp_multicast" and scope == "loopback"
    # Only where the kernel filters (socketcan): python-can filters other interfaces in software
    # inside recv(), and recv(timeout=0) then returns None at the first rejected frame even with
    # more frames queued, so a reader that drains until None would stop at every foreign frame
    # (a bus flood would starve it of feedback). Foreign ids are ignored by the codec anyway.
    if can_filters is not None and kwargs.get("interface") == "socketcan":
        kwargs.setdefault("can_filters", can_filters)
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise BoomdError(f"{where}: cannot open: {exc}") from None
    if loopback:
        try:
            if bus._multicast.ip_version != 4:
                bus.shutdown()
                raise BoomdError(f"{where}: an IPv6 group cannot be kept on the loopback (Linux's lo has no IPv6 "
                                 "multicast); use an IPv4 group such as 239.74.163.2, or multicast_interfaces: all")
            _keep_on_loopback(bus)
        except (AttributeError, OSError) as exc:
            bus.shutdown()
            raise BoomdError(f"{where}: cannot keep python-can {can.__version__}'s udp_multicast on the loopback "
                             f"({exc}); multicast_interfaces: all uses it on every interface") from None
    return bus


def _keep_on_loopback(bus) -> None:
    """Replace the bus's socket by one bound to the group address (no unicast reaches it), member
    of the group on the loopback only, sending on the loopback only. python-can keeps the socket
    in `bus._multicast._socket` and reads it with recvmsg; nothing else of it changes."""
    mc = bus._multicast
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", mc.hop_limit))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(_LOOPBACK))
        sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
        if mc.timestamp_nanosecond:
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        sock.bind((mc.group, mc.port))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(mc.group) + socket.inet_aton(_LOOPBACK))
    except OSError:
        sock.close()
        raise
    old, mc._socket = mc._socket, sock
    old.close()
