"""What tests marked `@pytest.mark.vcan` rely on: a real SocketCAN interface (vcan0).

Imported by tests/conftest.py, so that in any test file the marker alone is enough:
- without a usable vcan interface, vcan-marked tests are skipped with the reason;
- with BOOMD_REQUIRE_VCAN=1 (set by scripts/vcan/test, which runs them inside User-Mode
  Linux or on the host's vcan0) a missing interface is an error instead, so a broken set-up
  can never pass as "all skipped";
- fixtures: `vcan_channel` (the interface name: BOOMD_VCAN_CHANNEL, default vcan0) and
  `vcan_bus` (opens python-can socketcan buses on it and shuts them down afterwards).
"""

from __future__ import annotations

import os
import socket

import pytest

ARPHRD_CAN = 280  # /sys/class/net/*/type of a CAN interface
IFF_UP = 0x1


def channel_name() -> str:
    return os.environ.get("BOOMD_VCAN_CHANNEL", "vcan0")


def vcan_unavailable(channel: str | None = None) -> str | None:
    """Why SocketCAN on `channel` can't be used here, or None when it can."""
    channel = channel or channel_name()
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as exc:
        return f"this kernel has no SocketCAN (socket(AF_CAN): {exc})"
    sock.close()
    base = f"/sys/class/net/{channel}"
    if not os.path.isdir(base):
        return f"no {channel} interface (create one: see README, 'Tests on virtual CAN')"
    try:
        with open(f"{base}/type") as f:
            kind = int(f.read())
        with open(f"{base}/flags") as f:
            flags = int(f.read(), 16)
    except (OSError, ValueError) as exc:
        return f"cannot read {base}: {exc}"
    if kind != ARPHRD_CAN:
        return f"{channel} is not a CAN interface (link type {kind})"
    if not flags & IFF_UP:
        return f"{channel} is down (ip link set {channel} up)"
    return None


def pytest_collection_modifyitems(config, items):
    marked = [item for item in items if item.get_closest_marker("vcan") is not None]
    if not marked:
        return
    reason = vcan_unavailable()
    if reason is None:
        return
    if os.environ.get("BOOMD_REQUIRE_VCAN") == "1":
        raise pytest.UsageError(f"BOOMD_REQUIRE_VCAN=1 but {reason}")
    skip = pytest.mark.skip(reason=f"vcan: {reason}")
    for item in marked:
        item.add_marker(skip)


@pytest.fixture
def vcan_channel() -> str:
    """The SocketCAN interface the vcan tests use."""
    return channel_name()


@pytest.fixture
def vcan_bus(vcan_channel):
    """Opens python-can socketcan buses on the vcan interface; all are shut down afterwards.
    `vcan_bus(can_filters=…, receive_own_messages=…)` takes python-can's Bus arguments."""
    import can

    buses = []

    def open_bus(**kwargs):
        bus = can.Bus(interface="socketcan", channel=vcan_channel, **kwargs)
        buses.append(bus)
        return bus

    yield open_bus
    for bus in buses:
        bus.shutdown()
