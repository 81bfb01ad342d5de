"""systemd notify against a real AF_UNIX datagram socket, as the service manager listens."""

import socket
import threading
import time

import pytest

from boomd.notify import Notifier
from daemon_harness import Rig


@pytest.fixture
def listener(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    got = []

    def read():
        while True:
            try:
                data = sock.recv(4096)
            except OSError:
                return
            if not data:
                return
            got.append((time.monotonic(), data.decode()))

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    yield path, got
    sock.close()


def wait_for(got, n, timeout=2.0):
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        time.sleep(0.01)


def test_notifier_fields(listener):
    path, got = listener
    n = Notifier(path)
    assert n.enabled
    assert n.ready("WAITING")
    assert n.watchdog()
    assert n.status("IDLE hole 3")
    assert n.stopping()
    wait_for(got, 4)
    assert [g[1] for g in got] == ["READY=1\nSTATUS=WAITING", "WATCHDOG=1", "STATUS=IDLE hole 3", "STOPPING=1"]


def test_abstract_socket_and_absent_socket(monkeypatch):
    name = f"boomd-test-{time.monotonic_ns()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    try:
        assert Notifier(f"@{name}").ready()
        assert sock.recv(100) == b"READY=1"
    finally:
        sock.close()
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    quiet = Notifier()
    assert not quiet.enabled and not quiet.watchdog()  # outside systemd: a no-op


def test_watchdog_interval(monkeypatch):
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    assert Notifier.watchdog_interval_s() == 2.0
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert Notifier.watchdog_interval_s() is None  # meant for another process


def test_daemon_ready_watchdog_status_and_no_watchdog_on_a_stalled_cycle(listener, tmp_path, model, monkeypatch):
    path, got = listener
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    r = Rig(tmp_path, model, notifier=Notifier())
    stalled = 6

    def on_cycle(rec):
        r.nodes.advance(r.dt)
        if rec["cycle"] == stalled:
            r.clock.advance(2.5 * r.dt)  # this cycle overran by far

    r.daemon.on_cycle = on_cycle
    try:
        r.daemon.run(max_cycles=12, install_signals=False)
    finally:
        r.close()
    wait_for(got, 13)
    msgs = [m for _, m in got]
    assert msgs[0].startswith("READY=1") and "STATUS=WAITING" in msgs[0]
    watchdogs = [m for m in msgs if "WATCHDOG=1" in m]
    assert len(watchdogs) == 12 - 1 == r.daemon.stats.good_cycles  # every good cycle, not the stalled one
    assert any("STATUS=IDLE" in m for m in msgs)
    assert msgs[-1].startswith("STOPPING=1")


def test_no_watchdog_while_the_loop_stalls(tmp_path, model, monkeypatch):
    """Real time, scaled ×2: the loop blocks 0.5 s inside cycle 5. Nothing pings systemd while
    it is blocked (no watchdog thread hides a stall), and the overrun cycle sends no WATCHDOG."""
    from boomd.clock import ScaledClock

    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.setblocking(False)
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    r = Rig(tmp_path, model, notifier=Notifier(), feedback={"max_age_ms": 1000})
    r.daemon.clock = r.clock = ScaledClock(2.0)
    seen = {}

    def drain():
        out = []
        while True:
            try:
                out.append(sock.recv(4096).decode())
            except BlockingIOError:
                return out

    def on_cycle(rec):
        r.nodes.advance(r.dt)
        if rec["cycle"] == 5:
            seen["before"] = drain()
            seen["good_before"] = r.daemon.stats.good_cycles
            time.sleep(0.5)
            seen["during"] = drain()

    r.daemon.on_cycle = on_cycle
    try:
        r.daemon.run(max_cycles=10, install_signals=False)
    finally:
        r.close()
    after = drain()
    sock.close()
    # (the machine is shared: another cycle may overrun too, so count against good cycles)
    assert sum("WATCHDOG=1" in m for m in seen["before"]) == seen["good_before"] >= 1
    assert seen["during"] == []
    good_after = r.daemon.stats.good_cycles - seen["good_before"]
    assert sum("WATCHDOG=1" in m for m in after) == good_after <= 5  # the stalled cycle 5 sent none
    assert r.daemon.stats.overruns >= 1


def test_systemd_unit_is_a_notify_service_with_a_watchdog():
    import configparser
    from pathlib import Path

    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read(Path(__file__).resolve().parents[1] / "systemd" / "boomd.service")
    service = unit["Service"]
    assert service["Type"] == "notify" and service["Restart"] == "on-failure"
    assert service["WatchdogSec"].rstrip("s").replace(".", "").isdigit()
    assert " run --config " in service["ExecStart"] and service["KillSignal"] == "SIGTERM"
    assert "AF_CAN" in service["RestrictAddressFamilies"] and "AF_UNIX" in service["RestrictAddressFamilies"]
