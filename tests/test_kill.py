"""SIGKILL mid-seek, then restart (issue 11, item 6d): `boomd run` as its own process seeks a hole
through the sim bridge (in this process) over python-can's udp_multicast; killed without a word,
the nodes stop 300 ms after its last command (comm-lost); a new daemon on the same bus never
moves the boom until the operator commands again, and then it does."""

import signal
import subprocess
import sys
import time
import uuid

import can
import numpy as np
import pytest
import yaml

pytest.importorskip("mujoco")

from boomd.can import Codec, CommandFrame, DaemonState, E2EError, NodeStatus, OperatorCommand  # noqa: E402
from boomd.config import load_config  # noqa: E402
from sim_bridge.bridge import Bridge  # noqa: E402
from sim_bridge.config import load_bridge_config  # noqa: E402
from sim_bridge.operator_panel import OperatorPanel  # noqa: E402

SCALE = 2.0


@pytest.fixture
def bus_config():
    """A multicast group and port of this test's own (Linux hands every group on a port to every
    socket bound to it)."""
    n = uuid.uuid4().int
    config = {"interface": "udp_multicast", "channel": f"239.75.{n % 250 + 1}.{(n >> 8) % 250 + 1}",
              "options": {"port": 44100 + (n >> 16) % 700}}
    try:
        probe = can.Bus(interface="udp_multicast", channel=config["channel"], **config["options"])
    except Exception as exc:  # noqa: BLE001 - no multicast on this host
        pytest.skip(f"udp_multicast unavailable: {exc}")
    probe.shutdown()
    return config


def _daemon_config(tmp_path, bus_config):
    raw = load_config().raw
    raw["bus"] = bus_config
    raw["controller"] = "resolved-rate"
    raw["timing"]["time_scale"] = SCALE
    raw["logging"]["enabled"] = False
    raw["systemd"]["notify"] = False
    raw["feedback"]["max_age_ms"] = 200  # about processes, not timing: spare them a busy machine's hiccups
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def _start(path, out):
    return subprocess.Popen([sys.executable, "-u", "-m", "boomd", "run", "--config", str(path)],
                            stdout=out, stderr=subprocess.STDOUT)


def _wait(predicate, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_sigkill_mid_seek_then_restart_never_moves_without_a_command(bus_config, tmp_path):
    codec = Codec()
    path = _daemon_config(tmp_path, bus_config)
    bridge = Bridge(load_bridge_config().with_overrides(time_scale=SCALE, bus=bus_config))
    panel = OperatorPanel(bridge.codec, None, ["C01"]).host(bridge)
    bridge.after_tick.append(panel.poll)
    bridge.start()
    watch = can.Bus(interface="udp_multicast", channel=bus_config["channel"], **bus_config["options"])
    out = open(tmp_path / "daemons.out", "w")
    daemons = [_start(path, out)]
    try:
        assert _wait(lambda: panel.status is not None and panel.status.state == DaemonState.SEEKING
                     and panel.status.step_count > 20, 90), panel.status
        assert np.any(np.abs(bridge.plant.q_dot) > 0.1 * bridge.model.a_max)
        daemons[0].send_signal(signal.SIGKILL)
        daemons[0].wait(timeout=10)
        t_kill = bridge.t
        bridge.after_tick.remove(panel.poll)  # the operator does nothing from here on
        assert _wait(lambda: bridge.node_status() == [NodeStatus.COMM_LOST_STOP] * 8, 10)
        lost = [t for t, text in bridge.events if "comm-lost" in text]
        assert len(lost) == 8 and all(t_kill <= t <= t_kill + 0.3 + 0.3 for t in lost), (t_kill, lost)
        t_rest = bridge.t + 1.5
        assert _wait(lambda: bridge.t >= t_rest, 10)
        assert np.all(np.abs(bridge.plant.q_dot) < 0.01 * bridge.model.a_max)
        q_rest = bridge.plant.q.copy()

        while watch.recv(0.0) is not None:  # only the new daemon's frames from here on
            pass
        daemons.append(_start(path, out))
        seen, idle = [], {}

        def idle_for_4_simulated_s():
            _frames(watch, codec, seen)
            if "t" not in idle and any(not isinstance(f, CommandFrame) and f.state == DaemonState.IDLE for f in seen):
                idle["t"] = bridge.t
            return "t" in idle and bridge.t >= idle["t"] + 4.0

        assert _wait(idle_for_4_simulated_s, 60)
        commands = [f for f in seen if isinstance(f, CommandFrame)]
        states = {DaemonState(f.state).name for f in seen if not isinstance(f, CommandFrame)}
        assert len(commands) >= 8 * 30
        assert not any(f.enable or f.rate != 0.0 for f in commands), [f for f in commands if f.enable][:3]
        assert "SEEKING" not in states and "ALIGNED" not in states
        assert np.all(np.abs(bridge.plant.q - q_rest) <= 2 * bridge.plant.encoders.resolution)

        # A new operator command, and only that, moves it: the check above would have seen motion.
        panel.send(OperatorCommand.SEEK, 0)
        seen = []
        moving = _wait(lambda: any(f.enable and f.rate != 0.0 for f in _frames(watch, codec, seen)), 20)
        assert moving, (sorted({DaemonState(f.state).name for f in seen if not isinstance(f, CommandFrame)}),
                        (tmp_path / "daemons.out").read_text()[-3000:])
    finally:
        for d in daemons:
            if d.poll() is None:
                d.send_signal(signal.SIGTERM)
                try:
                    d.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    d.kill()
        watch.shutdown()
        bridge.close()
        out.close()


def _frames(bus, codec, seen):
    """The command frames waiting on the bus (every decoded frame is kept in `seen`)."""
    out = []
    while (msg := bus.recv(0.0)) is not None:
        kind = codec.kind(msg.arbitration_id)
        if kind and kind[0] in ("command", "status"):
            try:
                frame = codec.decode(msg)
            except E2EError:
                continue
            seen.append(frame)
            if isinstance(frame, CommandFrame):
                out.append(frame)
    return out
