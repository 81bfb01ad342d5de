"""The joint nodes on a python-can virtual bus against a minimal scripted peer (the daemon's
side of the protocol done by hand through the same codec): feedback, commands, the comm-lost
stop and the enable toggle, every injected fault as seen on the bus, the time-scale check."""

import time
import uuid

import can
import numpy as np
import pytest

pytest.importorskip("mujoco")

from boomd.can import AliveCounter, Codec, E2EError, FeedbackFrame, NodeStatus  # noqa: E402
from sim_bridge.bridge import Bridge  # noqa: E402
from sim_bridge.config import BridgeConfig, ValveParams  # noqa: E402
from sim_bridge.faults import Fault  # noqa: E402
from sim_bridge.nodes import FLOOD_ID  # noqa: E402


class Peer:
    """The daemon's half, scripted: one rate command per joint per cycle, and a receive log."""

    def __init__(self, channel):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.codec = Codec()
        self.counters = [AliveCounter() for _ in range(8)]

    def command(self, rates, enable=True, corrupt=False):
        for j in range(8):
            msg = self.codec.encode_command(j, float(rates[j]), enable, self.counters[j].next())
            if corrupt:
                msg.data[0] ^= 0xFF
            self.bus.send(msg)

    def frames(self):
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            out.append(msg)
        return out

    def feedback(self):
        fb = {}
        for msg in self.frames():
            try:
                frame = self.codec.decode(msg)
            except E2EError:
                continue
            if isinstance(frame, FeedbackFrame):
                fb.setdefault(frame.joint, []).append(frame)
        return fb


@pytest.fixture
def rig(model):
    channel = f"test-{uuid.uuid4().hex}"
    peer = Peer(channel)
    made = []

    def make(faults=None, **config):
        bus = can.Bus(interface="virtual", channel=channel)
        bridge = Bridge(BridgeConfig(**config), bus=bus, faults=faults, model=model, record=True)
        made.append(bridge)
        return bridge

    yield make, peer
    for b in made:
        b.close()
        b.bus.shutdown()
    peer.bus.shutdown()


def cycle(bridge, peer, rates, enable=True, n=1, corrupt=False):
    """n daemon cycles in lock step: commands, then 10 bridge ticks (100 ms)."""
    for _ in range(n):
        peer.command(rates, enable, corrupt)
        for _ in range(10):
            bridge.tick()


def test_feedback_every_10_ms_e2e_valid_and_quantised(rig, model):
    make, peer = rig
    bridge = make()
    counts = np.rint(bridge.plant.q / bridge.plant.encoders.resolution)  # at rest (settled under gravity)
    cycle(bridge, peer, np.zeros(8), enable=False, n=2)
    fb = peer.feedback()
    assert sorted(fb) == list(range(8))
    codec = peer.codec
    for j, frames in fb.items():
        assert len(frames) == 20  # 200 ms at 100 Hz
        counters = [f.counter for f in frames]
        assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
        for f in frames:
            assert f.status == NodeStatus.OK
            assert f.position == pytest.approx(f.position_raw * codec.resolution(j))
            assert abs(f.position_raw - counts[j]) <= 1  # at rest ± one count of noise
    assert codec.resolution(0) == pytest.approx(2 * np.pi / 2 ** 18)
    assert codec.resolution(2) == pytest.approx(0.05)


def test_commands_move_the_joints_with_lag(rig, model):
    make, peer = rig
    bridge = make(valve=ValveParams(gain_error=0.0))
    rates = 0.5 * model.a_max * np.array([1, 1, 1, -1, 1, 1, 1, 1])
    cycle(bridge, peer, rates, n=20)
    moved = bridge.plant.q
    expected = rates * (2.0 - 0.02 - 0.15)
    np.testing.assert_allclose(moved, expected, rtol=0.06, atol=2e-3)
    assert bridge.nodes.stats["commands"] == 160
    # Disabled commands stop the joints.
    cycle(bridge, peer, rates, enable=False, n=10)
    assert np.all(np.abs(bridge.plant.q_dot) < 1e-3 * model.a_max + 1e-6)


def test_comm_lost_stop_needs_an_enable_toggle(rig, model):
    make, peer = rig
    bridge = make()
    rates = 0.5 * model.a_max
    cycle(bridge, peer, rates, n=5)
    assert np.all(np.abs(bridge.plant.q_dot) > 0.1 * model.a_max)
    # The daemon goes quiet (its last command came 100 ms ago, at the cycle's start): after
    # 300 ms (+ a tick) every node stops and says so.
    for _ in range(19):
        bridge.tick()
    assert bridge.node_status() == [NodeStatus.OK] * 8
    for _ in range(3):
        bridge.tick()
    assert bridge.node_status() == [NodeStatus.COMM_LOST_STOP] * 8
    for _ in range(100):  # the spool closes with its lag
        bridge.tick()
    assert np.all(np.abs(bridge.plant.q_dot) < 0.005 * model.a_max)
    fb = peer.feedback()
    assert fb[0][-1].status == NodeStatus.COMM_LOST_STOP
    # Commands with enable on again do not restart it ...
    q_stopped = bridge.plant.q.copy()
    cycle(bridge, peer, rates, n=5)
    assert np.all(np.abs(bridge.plant.q - q_stopped) < 0.01 * model.a_max)  # only the last of the lag
    assert bridge.node_status() == [NodeStatus.COMM_LOST_STOP] * 8
    # ... enable off, then on, does.
    cycle(bridge, peer, rates, enable=False, n=1)
    assert bridge.node_status() == [NodeStatus.OK] * 8
    cycle(bridge, peer, rates, n=10)
    assert np.all(np.abs(bridge.plant.q - q_stopped) > 0.3 * model.a_max)
    assert any("comm-lost" in text for _, text in bridge.events)


def test_corrupt_commands_are_not_valid_commands(rig, model):
    make, peer = rig
    bridge = make()
    cycle(bridge, peer, 0.5 * model.a_max, n=2)
    cycle(bridge, peer, 0.5 * model.a_max, n=4, corrupt=True)  # 400 ms of bad CRCs
    assert bridge.node_status() == [NodeStatus.COMM_LOST_STOP] * 8
    assert bridge.nodes.stats["bad_frames"] == 32


def _fault_run(make, peer, fault, cycles=10, rates=None, model=None):
    bridge = make(faults=[fault])
    cycle(bridge, peer, np.zeros(8) if rates is None else rates, n=cycles)
    return bridge, peer.frames()


def _decoded(codec, frames, joint):
    out = []
    for msg in frames:
        if msg.arbitration_id == codec.feedback_ids[joint]:
            try:
                out.append(codec.decode(msg))
            except E2EError:
                out.append("bad")
    return out


def test_node_silent(rig):
    make, peer = rig
    _, frames = _fault_run(make, peer, Fault(0.3, "node_silent", joint=5, duration_s=0.5))
    got = _decoded(peer.codec, frames, 4)
    assert len(got) == 100 - 50 and len(_decoded(peer.codec, frames, 3)) == 100


def test_frozen_counter(rig):
    make, peer = rig
    _, frames = _fault_run(make, peer, Fault(0.5, "frozen_counter", joint=2))
    got = _decoded(peer.codec, frames, 1)
    assert len({f.counter for f in got[60:]}) == 1 and len({f.counter for f in got[:40]}) == 16


def test_bad_crc(rig):
    make, peer = rig
    _, frames = _fault_run(make, peer, Fault(0.5, "bad_crc", joint=3, duration_s=0.2))
    got = _decoded(peer.codec, frames, 2)
    assert got.count("bad") == 20 and all(g == "bad" for g in got[49:69])  # frame i leaves at (i + 1)·10 ms


def test_stale_position_freezes_the_reading(rig, model):
    make, peer = rig
    rates = 0.5 * model.a_max
    _, frames = _fault_run(make, peer, Fault(0.5, "stale_position", joint=1, duration_s=0.3), rates=rates)
    got = _decoded(peer.codec, frames, 0)
    raws = [f.position_raw for f in got]
    assert len(set(raws[48:79])) == 1 and len(set(raws[79:])) == len(raws[79:])  # frozen, then moving again
    counters = [f.counter for f in got]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))  # the node itself is alive


def test_noise_burst_and_drift(rig, model):
    make, peer = rig
    _, frames = _fault_run(make, peer, Fault(0.5, "noise_burst", joint=4, duration_s=0.3, noise=0.01))
    pos = np.array([f.position for f in _decoded(peer.codec, frames, 3)])
    assert np.std(pos[49:79]) > 0.005 and np.std(pos[:49]) < 1e-4
    make2, peer2 = rig
    _, frames = _fault_run(make2, peer2, Fault(0.2, "encoder_drift", joint=8, drift_per_s=10.0))
    pos = np.array([f.position for f in _decoded(peer2.codec, frames, 7)])
    assert pos[-1] == pytest.approx(8.0, abs=0.3) and abs(pos[10]) < 0.2


def test_stuck_joint(rig, model):
    make, peer = rig
    bridge, _ = _fault_run(make, peer, Fault(0.0, "stuck_joint", joint=6, duration_s=5), rates=0.5 * model.a_max)
    assert abs(bridge.plant.q[5]) < 1e-3 and abs(bridge.plant.q[4]) > 0.02  # stuck: only the servo sag moves


def test_delay(rig):
    make, peer = rig
    bridge = make(faults=[Fault(0.0, "delay", joint=7, delay_ms=50)])
    for _ in range(3):
        bridge.tick()
    assert len(_decoded(peer.codec, peer.frames(), 6)) == 0
    for _ in range(5):
        bridge.tick()
    got = _decoded(peer.codec, peer.frames(), 6)
    assert len(got) == 3  # frames of 10, 20, 30 ms leave at 60, 70, 80 ms


def test_bus_flood(rig):
    make, peer = rig
    _, frames = _fault_run(make, peer, Fault(0.5, "bus_flood", duration_s=0.5, rate_hz=1000))
    foreign = [m for m in frames if m.arbitration_id == FLOOD_ID]
    assert len(foreign) == 500 and peer.codec.kind(FLOOD_ID) is None


def _peer_loop(peer, model, period_wall_s, seconds, until=lambda: False):
    """Cycle like the daemon: absolute deadlines, an overrun is skipped, never caught up."""
    deadline = time.monotonic()
    t_end = deadline + seconds
    while time.monotonic() < t_end and not until():
        peer.command(0.2 * model.a_max)
        deadline += period_wall_s
        now = time.monotonic()
        while deadline < now:
            deadline += period_wall_s
        time.sleep(deadline - now)


def _realtime_rig(model, time_scale):
    channel = f"test-{uuid.uuid4().hex}"
    peer = Peer(channel)
    bridge = Bridge(BridgeConfig(time_scale=time_scale), bus=can.Bus(interface="virtual", channel=channel), model=model)
    return bridge, peer


def test_time_scale_mismatch_is_refused(model):
    """A bridge at 4× and a daemon-like peer cycling in real time: the bridge refuses."""
    bridge, peer = _realtime_rig(model, 4.0)
    bridge.start()
    try:
        _peer_loop(peer, model, 0.1, 10.0, until=lambda: bridge.mismatch is not None)
    finally:
        bridge.stop()
    assert bridge.mismatch and "time scale mismatch" in bridge.mismatch and "--time-scale" in bridge.mismatch
    assert "about 1×" in bridge.mismatch
    assert bridge.node_status() == [NodeStatus.FAULT] * 8
    bridge.close()
    bridge.bus.shutdown()
    peer.bus.shutdown()


def test_a_daemon_that_overruns_for_a_while_is_not_taken_for_another_scale(model):
    """At the bridge's scale, but for 30 cycles in a row every other one is skipped (a starved or
    paused machine): late cycles, not a mismatch; the nodes keep moving."""
    bridge, peer = _realtime_rig(model, 4.0)
    bridge.start()
    period = 0.1 / 4.0
    try:
        for stretch, skip in ((40, 1), (30, 2), (30, 1)):
            deadline = time.monotonic()
            for _ in range(stretch):
                peer.command(0.2 * model.a_max)
                deadline += skip * period
                time.sleep(max(0.0, deadline - time.monotonic()))
    finally:
        bridge.stop()
    assert bridge.mismatch is None and bridge.node_status() == [NodeStatus.OK] * 8, bridge.summary()
    bridge.close()
    bridge.bus.shutdown()
    peer.bus.shutdown()


def test_matching_time_scale_is_accepted(model):
    bridge, peer = _realtime_rig(model, 4.0)
    wall0 = time.monotonic()
    bridge.start()
    try:
        _peer_loop(peer, model, 0.1 / 4.0, 2.0)
    finally:
        bridge.stop()
    wall = time.monotonic() - wall0
    assert bridge.mismatch is None and bridge.node_status() == [NodeStatus.OK] * 8, bridge.summary()
    # Simulated time ran at 4× the wall clock (measured, not assumed: a loaded machine runs the
    # loop long), less what a starved CPU made it slip.
    assert bridge.t + bridge.slipped_s == pytest.approx(4.0 * wall, rel=0.1)
    bridge.close()
    bridge.bus.shutdown()
    peer.bus.shutdown()
