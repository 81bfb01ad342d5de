"""Who can reach the daemon's bus from outside: python-can's udp_multicast stays on the loopback
unless `bus.multicast_interfaces: all`, and an operator command on the in-process `virtual` bus
says why no daemon answers it."""

import socket
import time
import uuid

import can
import pytest
import yaml

from boomd.can import open_bus
from boomd.cli import main
from boomd.config import parse_config
from boomd.errors import ValidationError
from daemon_harness import config_dict


@pytest.fixture
def group():
    n = uuid.uuid4().int
    spec = {"interface": "udp_multicast", "channel": f"239.75.{n % 250 + 1}.{(n >> 8) % 250 + 1}",
            "options": {"port": 44000 + (n >> 16) % 900}}
    try:
        can.Bus(interface="udp_multicast", channel=spec["channel"], **spec["options"]).shutdown()
    except Exception as exc:  # noqa: BLE001 - no multicast on this host
        pytest.skip(f"udp_multicast unavailable: {exc}")
    return spec


def frames(bus, seconds=0.3) -> list[int]:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        msg = bus.recv(0.05)
        if msg is not None:
            out.append(msg.arbitration_id)
    return out


def network_sender(spec):
    """python-can's own bus, which sends on the default route's interface (the network's side),
    or a skip where this host has no such interface."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(("192.0.2.1", 9))  # no packet is sent: asks for the default route's address
        if probe.getsockname()[0].startswith("127."):
            pytest.skip("no network interface besides the loopback")
    except OSError:
        pytest.skip("no default route")
    finally:
        probe.close()
    return can.Bus(interface="udp_multicast", channel=spec["channel"], **spec["options"])


def send(bus, can_id):
    bus.send(can.Message(arbitration_id=can_id, data=b"\x01", is_extended_id=False))


def test_boomd_buses_talk_on_the_loopback_and_hear_nothing_from_the_network(group):
    daemon, bridge = open_bus(group), open_bus(group)
    outsider = network_sender(group)
    try:
        send(bridge, 0x101)
        assert 0x101 in frames(daemon)
        send(outsider, 0x102)
        assert 0x102 not in frames(daemon)
        stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a unicast datagram to the port
        stray.sendto(b"\x00" * 16, ("127.0.0.1", group["options"]["port"]))
        stray.close()
        assert frames(daemon) == []
    finally:
        for bus in (daemon, bridge, outsider):
            bus.shutdown()


def test_multicast_interfaces_all_is_python_cans_own_bus(group):
    daemon = open_bus({**group, "multicast_interfaces": "all"})
    outsider = network_sender(group)
    try:
        send(outsider, 0x103)
        assert 0x103 in frames(daemon)
    finally:
        daemon.shutdown()
        outsider.shutdown()


@pytest.mark.parametrize("bus, what", [
    ({"interface": "udp_multicast", "channel": "239.1.2.3", "multicast_interfaces": "eth0"}, "not one of"),
    ({"interface": "virtual", "channel": "x", "multicast_interfaces": "all"}, "only for interface udp_multicast"),
])
def test_the_config_key_is_checked(bus, what):
    with pytest.raises(ValidationError) as err:
        parse_config(config_dict(bus=bus), "rig.yaml")
    assert "rig.yaml: bus.multicast_interfaces" in str(err.value) and what in str(err.value)


def test_an_ipv6_group_cannot_stay_on_the_loopback():
    from boomd.errors import BoomdError

    with pytest.raises(BoomdError, match="IPv6 group cannot be kept on the loopback"):
        open_bus({"interface": "udp_multicast", "channel": "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173",
                  "options": {"port": 44999}})


def test_status_on_the_virtual_bus_says_why_it_times_out(tmp_path, capsys):
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(config_dict(bus={"interface": "virtual", "channel": f"alone-{uuid.uuid4().hex[:6]}"})))
    assert main(["status", "--config", str(path), "--timeout", "0.2"]) == 2
    err = capsys.readouterr().err
    assert f"{path}: bus.interface is virtual" in err and "no other process" in err
    assert len(err.strip().splitlines()) == 1
