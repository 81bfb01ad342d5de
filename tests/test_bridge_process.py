"""The bridge and the daemon as separate processes on a bus that crosses processes (python-can's
udp_multicast on the loopback; vcan where the kernel has it): `boomd sim` on its own, and the
nodes' comm-lost stop when the daemon process is killed."""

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

from boomd.can import Codec, DaemonState, FeedbackFrame, NodeStatus  # noqa: E402
from boomd.config import load_config  # noqa: E402
from sim_bridge.bridge import Bridge  # noqa: E402
from sim_bridge.config import load_bridge_config  # noqa: E402
from sim_bridge.operator_panel import OperatorPanel  # noqa: E402


@pytest.fixture
def multicast():
    """A multicast group and port of its own: Linux delivers every group joined on a port to
    every socket bound to it, so parallel runs must differ in the port."""
    n = uuid.uuid4().int
    bus_config = {"interface": "udp_multicast", "channel": f"239.74.{n % 250 + 1}.{(n >> 8) % 250 + 1}",
                  "options": {"port": 43200 + (n >> 16) % 700}}
    try:
        bus = can.Bus(interface="udp_multicast", channel=bus_config["channel"], **bus_config["options"])
    except Exception as exc:  # noqa: BLE001 - no multicast on this host
        pytest.skip(f"udp_multicast unavailable: {exc}")
    yield bus_config, bus
    bus.shutdown()


def test_boomd_sim_runs_as_its_own_process(multicast, tmp_path):
    bus_config, bus = multicast
    config = tmp_path / "bridge.yaml"
    config.write_text(yaml.safe_dump({"time_scale": 2.0, "bus": bus_config}))
    proc = subprocess.Popen([sys.executable, "-m", "boomd", "sim", "--config", str(config), "--duration", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    codec = Codec()
    seen: dict[int, list] = {}
    t_end = time.monotonic() + 20
    while time.monotonic() < t_end and proc.poll() is None:
        msg = bus.recv(0.1)
        if msg is not None and codec.kind(msg.arbitration_id) and codec.kind(msg.arbitration_id)[0] == "feedback":
            frame = codec.decode(msg)  # E2E checked
            assert isinstance(frame, FeedbackFrame)
            seen.setdefault(frame.joint, []).append(frame)
    out = proc.communicate(timeout=20)[0]
    assert proc.returncode == 0, out
    assert sorted(seen) == list(range(8)), out
    assert all(len(v) >= 100 for v in seen.values())  # 100 Hz per joint for 3 s of simulated time, minus start-up
    assert "8 joint nodes on udp_multicast" in out


def test_boomd_sim_refuses_a_bad_fault_script(tmp_path):
    bad = tmp_path / "f.yaml"
    bad.write_text("faults:\n  - {at_s: 1, kind: node_silent, joint: 2, colour: red}\n")
    proc = subprocess.run([sys.executable, "-m", "boomd", "sim", "--faults", str(bad), "--check"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "faults[0].colour" in proc.stderr and "line 2" in proc.stderr


NEAR_HOME = """\
name: near-home
holes:
  - {id: N1, collar_mm: [6800.0, 0.0, 300.0], toe_mm: [9800.0, 0.0, 300.0]}
  - {id: N2, collar_mm: [6800.0, 60.0, 340.0], toe_mm: [9800.0, 60.0, 340.0]}
"""


def _daemon_config(tmp_path, bus_config, scale, plan=None):
    raw = load_config().raw
    raw["bus"] = bus_config
    raw["plan"] = None if plan is None else str(plan)
    raw["controller"] = "resolved-rate"
    raw["timing"]["time_scale"] = scale
    raw["logging"]["enabled"] = False
    raw["systemd"]["notify"] = False
    raw["feedback"]["max_age_ms"] = 200  # these tests are about the bridge: spare them a busy machine's hiccups
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_operator_panel_mode_seeks_holes_with_a_daemon_process(multicast, tmp_path):
    """`boomd sim --panel` and `boomd run`, two processes: the panel seeks two holes in turn."""
    bus_config, _ = multicast
    plan = tmp_path / "near-home.yaml"
    plan.write_text(NEAR_HOME)
    bridge_yaml = tmp_path / "bridge.yaml"
    # Real time: two processes on their own clocks see this machine's pauses (up to ~160 ms) as
    # clock slips; at 2x each slip doubled in simulated time, and once a slip made the daemon's
    # motion check see a joint "not moving" (MOTION_DISAGREES) and the hole time out.
    bridge_yaml.write_text(yaml.safe_dump({"time_scale": 1.0, "bus": bus_config}))
    config = _daemon_config(tmp_path, bus_config, 1.0, plan)
    daemon = subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(config)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        sim = subprocess.run([sys.executable, "-m", "boomd", "sim", "--config", str(bridge_yaml), "--panel",
                              "--plan", str(plan), "--duration", "200"], capture_output=True, text=True, timeout=180)
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=20)
    assert sim.returncode == 0, sim.stdout + sim.stderr
    assert "operator: plan finished" in sim.stdout
    assert "hole N1: aligned" in sim.stdout and "hole N2: aligned" in sim.stdout, sim.stdout


def test_nodes_stop_when_the_daemon_process_is_killed(multicast, tmp_path):
    """`boomd run` seeks a hole through the bridge; SIGKILL it (no safe frames): 300 ms later
    every node reports comm-lost and the boom comes to rest."""
    bus_config, _ = multicast
    scale = 2.0
    path = _daemon_config(tmp_path, bus_config, scale)
    bridge = Bridge(load_bridge_config().with_overrides(time_scale=scale, bus=bus_config))
    panel = OperatorPanel(bridge.codec, None, ["C01"]).host(bridge)
    bridge.after_tick.append(panel.poll)
    bridge.start()
    daemon = subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(path)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:
            s = panel.status
            if s is not None and s.state == DaemonState.SEEKING and s.step_count > 20:
                break
            time.sleep(0.05)
        assert panel.status is not None and panel.status.state == DaemonState.SEEKING
        assert np.any(np.abs(bridge.plant.q_dot) > 0.1 * bridge.model.a_max)
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(timeout=10)
        t_kill = bridge.t
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end and bridge.node_status() != [NodeStatus.COMM_LOST_STOP] * 8:
            time.sleep(0.02)
        assert bridge.node_status() == [NodeStatus.COMM_LOST_STOP] * 8
        lost = [t for t, text in bridge.events if "comm-lost" in text]
        assert len(lost) == 8 and all(t_kill <= t <= t_kill + 0.3 + 0.3 for t in lost), (t_kill, lost)
        t_rest = bridge.t + 1.5
        while time.monotonic() < t_end and bridge.t < t_rest:
            time.sleep(0.02)
        assert np.all(np.abs(bridge.plant.q_dot) < 0.01 * bridge.model.a_max)
    finally:
        if daemon.poll() is None:
            daemon.kill()
        bridge.close()
