"""The sim bridge and the daemon as two processes on real SocketCAN (vcan0; UML in CI): the
bridge's feedback through the kernel, and the operator panel mode seeking holes through a
`boomd run` daemon."""

import subprocess
import sys
import time

import pytest
import yaml

pytestmark = pytest.mark.vcan

pytest.importorskip("mujoco")

from boomd.can import Codec, FeedbackFrame  # noqa: E402
from boomd.config import load_config  # noqa: E402

NEAR_HOME = """\
name: near-home
holes:
  - {id: N1, collar_mm: [6800.0, 0.0, 300.0], toe_mm: [9800.0, 0.0, 300.0]}
  - {id: N2, collar_mm: [6800.0, 60.0, 340.0], toe_mm: [9800.0, 60.0, 340.0]}
"""


def test_boomd_sim_on_socketcan(vcan_channel, vcan_bus):
    bus = vcan_bus()
    proc = subprocess.Popen([sys.executable, "-m", "boomd", "sim", "--bus", f"socketcan:{vcan_channel}", "--duration", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    codec = Codec()
    seen = {}
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end and proc.poll() is None:
        msg = bus.recv(0.1)
        if msg is not None and (codec.kind(msg.arbitration_id) or ("",))[0] == "feedback":
            frame = codec.decode(msg)
            assert isinstance(frame, FeedbackFrame)
            seen.setdefault(frame.joint, 0)
            seen[frame.joint] += 1
    out = proc.communicate(timeout=60)[0]
    assert proc.returncode == 0, out
    assert sorted(seen) == list(range(8)) and min(seen.values()) >= 50, (seen, out)


def test_operator_panel_and_daemon_processes_on_socketcan(vcan_channel, tmp_path):
    plan = tmp_path / "near-home.yaml"
    plan.write_text(NEAR_HOME)
    raw = load_config().raw
    raw["bus"] = {"interface": "socketcan", "channel": vcan_channel}
    raw["plan"] = str(plan)
    raw["controller"] = "resolved-rate"
    raw["logging"]["enabled"] = False
    raw["systemd"]["notify"] = False
    raw["feedback"]["max_age_ms"] = 200  # one guest CPU for two processes: half speed, patient checks
    raw["timing"]["time_scale"] = 0.5
    # Processes and SocketCAN are under test here, not precision (tests/test_precision.py): the paper's 10 mm.
    raw["alignment"].update(precision_collar_mm=10.0, precision_toe_mm=10.0)
    config = tmp_path / "boomd.yaml"
    config.write_text(yaml.safe_dump(raw))
    sim = subprocess.Popen([sys.executable, "-m", "boomd", "sim", "--bus", f"socketcan:{vcan_channel}", "--panel",
                            "--plan", str(plan), "--time-scale", "0.5", "--max-resets", "10", "--duration", "120"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert "8 joint nodes on socketcan" in sim.stdout.readline()  # the nodes are up: start the daemon
    daemon = subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(config)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = sim.communicate(timeout=300)[0]
    finally:
        daemon.terminate()
        daemon.wait(timeout=30)
        if sim.poll() is None:
            sim.kill()
    assert sim.returncode == 0, out
    assert "hole N1: aligned" in out and "hole N2: aligned" in out, out
