"""Shared set-up for the daemon tests: a config, a virtual bus, and the sim bridge's own joint
nodes and plant (sim_bridge.nodes, sim_bridge.plant) with its fault vocabulary (sim_bridge.faults),
on bridge-ideal.yaml's valves and encoders: set-points pass at once and exactly, readings are
noise-free (a test asks for lag or noise where it is about them)."""

from __future__ import annotations

import copy
import dataclasses
import uuid
from pathlib import Path

import can
import numpy as np
import yaml

from boomd.can import Codec, OperatorCommand, open_bus
from boomd.clock import ManualClock
from boomd.config import default_config_path
from boomd.daemon import Daemon
from boomd.kinematics import forward
from boomd.notify import Notifier

IDEAL_BRIDGE = Path(__file__).resolve().parents[1] / "sim_bridge" / "data" / "bridge-ideal.yaml"

# A posture a little away from home: the test hole is where the bit is there.
Q_NEAR = np.array([0.03, 0.02, 40.0, 0.0, -0.02, 0.0, 0.0, 30.0])


def config_dict(**sections) -> dict:
    data = yaml.safe_load(default_config_path().read_text())
    data = copy.deepcopy(data)
    for key, value in sections.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key].update(value)
        else:
            data[key] = value
    return data


def near_plan(tmp_path: Path, model) -> Path:
    pose = forward(model, Q_NEAR)
    tip = pose.tip_mm
    toe = tip + 3000.0 * pose.direction
    far = forward(model, np.array([-0.2, 0.3, 600.0, 0.5, 0.2, -0.3, 0.4, 700.0]))
    plan = {"name": "test-near", "holes": [
        {"id": "N1", "collar_mm": [round(float(x), 3) for x in tip], "toe_mm": [round(float(x), 3) for x in toe]},
        {"id": "F2", "collar_mm": [round(float(x), 3) for x in far.tip_mm],
         "toe_mm": [round(float(x), 3) for x in far.tip_mm + 3000.0 * far.direction]},
    ]}
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(plan))
    return path


class BridgeNodes:
    """The bridge's eight nodes over its MuJoCo plant, on a python-can bus. Stepped by hand
    (`advance(dt)`: the bridge's ticks for dt of simulated time, commands read first) for a
    daemon on a ManualClock, or threaded in scaled real time (`start()` / `stop()`). Faults are
    the bridge's kinds, from now on: `inject(joint, kind, **keys)` (joint 0-based), `clear()`."""

    def __init__(self, bus: can.BusABC, codec: Codec, model, q0=None, time_scale: float = 1.0,
                 valve: dict | None = None, encoder: dict | None = None):
        from sim_bridge.bridge import Bridge
        from sim_bridge.config import load_bridge_config

        cfg = load_bridge_config(IDEAL_BRIDGE)
        cfg = cfg.with_overrides(start_q=np.zeros(model.n_joints) if q0 is None else np.asarray(q0, float),
                                 time_scale=time_scale, valve=dataclasses.replace(cfg.valve, **(valve or {})),
                                 encoder=dataclasses.replace(cfg.encoder, **(encoder or {})))
        self.bridge = Bridge(cfg, bus=bus, model=model, codec=codec, check_time_scale=False)
        self.plant, self.nodes, self.logic = self.bridge.plant, self.bridge.nodes, self.bridge.nodes.logic
        self.commands: list[tuple[float, int, float, bool]] = []  # (t, joint, rate, enable) received
        self.nodes.on_command = lambda f, t: self.commands.append((t, f.joint, f.rate, f.enable))

    @property
    def t(self) -> float:
        return self.plant.t

    @property
    def q(self) -> np.ndarray:
        return self.plant.q.copy()

    @property
    def v(self) -> np.ndarray:
        return self.plant.q_dot.copy()

    def inject(self, joint: int | None, kind: str, **keys) -> None:
        from sim_bridge.faults import parse_faults

        entry = {"at_s": round(self.plant.t, 9), "kind": kind, **keys}
        if joint is not None:
            entry["joint"] = joint + 1
        self.nodes.faults.faults += parse_faults({"faults": [entry]}, "test fault")

    def clear(self, joint: int | None = None) -> None:
        self.nodes.faults.faults = [f for f in self.nodes.faults.faults if joint is not None and f.joint != joint + 1]

    def nudge(self, joint: int, delta: float) -> None:
        """Move a joint by delta (rad or mm) between ticks, its servo with it: the boom creeps."""
        import mujoco

        boom = self.plant.boom
        step = delta * boom.scale[joint]
        boom.data.qpos[joint] += step
        boom.data.act[joint] += step
        mujoco.mj_forward(boom.mj, boom.data)

    def take_commands(self) -> None:
        self.nodes.drain(self.plant.t)

    def advance(self, dt: float) -> None:
        """Read the commands, then tick (physics, feedback) through dt seconds of simulated time."""
        for _ in range(max(1, int(round(dt / self.bridge.period_s)))):
            self.bridge.tick()

    def start(self) -> None:
        self.bridge.start()

    def stop(self) -> None:
        self.bridge.stop()


class Rig:
    """A daemon stepped by hand on a ManualClock, with joint nodes on a virtual bus."""

    def __init__(self, tmp_path: Path, model, q0=None, log: bool = False, notifier=None, valve: dict | None = None,
                 encoder: dict | None = None, **sections):
        self.channel = f"rig-{uuid.uuid4().hex[:8]}"
        sections.setdefault("plan", str(near_plan(tmp_path, model)))
        sections.setdefault("controller", "resolved-rate")  # whatever the packaged default is
        sections.setdefault("bus", {"interface": "virtual", "channel": self.channel})
        sections.setdefault("logging", {"dir": str(tmp_path / "logs")})
        # These nodes' valves are ideal (bridge-ideal.yaml): calibrate the compensation to that.
        sections["actuator"] = {"deadband_fraction": 0.0, **sections.get("actuator", {})}
        path = tmp_path / "boomd.yaml"
        path.write_text(yaml.safe_dump(config_dict(**sections)))
        from boomd.config import load_config

        self.config = load_config(path)
        self.codec = Codec(model=model)
        self.clock = ManualClock()
        self.daemon_bus = can.Bus(interface="virtual", channel=self.channel)  # as open_bus does off socketcan
        self.node_bus = can.Bus(interface="virtual", channel=self.channel)
        self.panel_bus = can.Bus(interface="virtual", channel=self.channel)
        self.nodes = BridgeNodes(self.node_bus, self.codec, model, q0=q0, valve=valve, encoder=encoder)
        self.daemon = Daemon(self.config, bus=self.daemon_bus, clock=self.clock, notifier=notifier or Notifier(enabled=False),
                             enable_log=log)
        self.dt = self.daemon.dt
        self.records = []
        self._op_counter = 0

    def open(self):
        self.daemon.open()
        return self

    def cycle(self, n: int = 1, nodes: bool = True):
        rec = None
        for _ in range(n):
            if nodes:
                self.nodes.advance(self.dt)
            else:
                self.nodes.take_commands()
            self.clock.advance(self.dt)
            rec = self.daemon.step()
            self.records.append(rec)
        return rec

    def until(self, state: str, max_cycles: int = 400) -> int:
        for i in range(max_cycles):
            if self.cycle()["state"] == state:
                return i + 1
        raise AssertionError(f"not {state} after {max_cycles} cycles: {self.daemon.status_text()}")

    def operator(self, command: OperatorCommand, hole: int | None = None) -> None:
        self._op_counter = (self._op_counter + 1) & 0xF
        self.panel_bus.send(self.codec.encode_operator(command, hole, self._op_counter))

    def commands_since(self, t: float):
        """Command frames the nodes decoded at node time ≥ t: (t, joint, rate, enable)."""
        self.nodes.take_commands()
        return [c for c in self.nodes.commands if c[0] >= t - 1e-9]

    def close(self):
        for b in (self.daemon_bus, self.node_bus, self.panel_bus):
            b.shutdown()


def udp_bus() -> dict:
    """A python-can udp_multicast bus config (across processes) with a multicast group and port
    of its own: python-can binds the port on all addresses, so a shared port would mix this
    test's frames with another run's on the same host."""
    rng = np.random.default_rng()
    group = f"239.{rng.integers(1, 255)}.{rng.integers(1, 255)}.{rng.integers(1, 255)}"
    return {"interface": "udp_multicast", "channel": group, "receive_own_messages": False,
            "options": {"port": int(rng.integers(20000, 60000))}}


def sigterm_run(tmp_path: Path, model, bus_cfg: dict, scale: float = 2.0) -> None:
    """Start `boomd run` as a subprocess on `bus_cfg`, play the joint nodes in this process,
    make it seek, SIGTERM it; assert exit 0, zero rates with enable off as each joint's last
    command, and a closed log."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import pytest

    from boomd.mcaplog import read_log

    repo = Path(__file__).resolve().parents[1]
    cfg = tmp_path / "boomd.yaml"
    # Generous feedback ages: this machine is shared and the test is about the shutdown path.
    cfg.write_text(yaml.safe_dump(config_dict(bus=bus_cfg, plan=str(near_plan(tmp_path, model)), controller="resolved-rate",
                                              feedback={"max_age_ms": 1000, "stale_position_ms": 5000},
                                              logging={"dir": str(tmp_path / "logs")})))
    codec = Codec(model=model)
    node_bus = open_bus(bus_cfg)
    nodes = BridgeNodes(node_bus, codec, model, time_scale=scale)
    env = dict(os.environ, PYTHONPATH=str(repo))
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(cfg), "--time-scale", str(scale)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        nodes.start()
        deadline = time.monotonic() + 30
        counter = 0
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if any(en for *_, en in nodes.commands[-8:]):
                break
            if nodes.commands:  # the daemon is up: ask it to seek (again, until it does)
                counter += 1
                node_bus.send(codec.encode_operator(OperatorCommand.RESET, None, counter & 0xF))
                counter += 1
                node_bus.send(codec.encode_operator(OperatorCommand.SEEK, 1, counter & 0xF))
        if not any(en for *_, en in nodes.commands):
            proc.kill()
            pytest.fail(f"daemon never enabled: {proc.communicate()}")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
        time.sleep(0.3)
    finally:
        nodes.stop()
        if proc.poll() is None:
            proc.kill()
        node_bus.shutdown()
    last = {}
    for _, j, rate, en in nodes.commands:
        last[j] = (rate, en)
    assert sorted(last) == list(range(8))
    assert all(rate == 0.0 and not en for rate, en in last.values()), last
    content = read_log(sorted((tmp_path / "logs").glob("*.mcap"))[-1])
    assert not content.truncated  # closed properly after the safe frames
    assert any("SHUTDOWN" in m["message"] for m in content.topic("/boomd/log"))
