"""Every injected fault kind against the real daemon (boomd.daemon) through the bridge, and the
reaction SPEC §7 names for it; the nodes' comm-lost stop when the daemon dies.

Bridge and daemon run in lock step (sim_bridge.session): the same frames, codec, checks and
limit layer as in real time, but deterministic whatever else the machine is doing.
"""

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("mujoco")

from boomd.can import NodeStatus  # noqa: E402
from boomd.config import load_config  # noqa: E402
from sim_bridge.config import load_bridge_config  # noqa: E402
from sim_bridge.faults import Fault  # noqa: E402
from sim_bridge.session import Session  # noqa: E402

AT = 3.0  # the fault starts while the daemon seeks the first hole from home (every joint moving)


def _session(faults, seconds, controller="resolved-rate", noise_counts=1):
    cfg = load_config()
    cfg.controller = controller
    cfg.logging["enabled"] = False
    cfg.systemd["notify"] = False
    bridge = load_bridge_config()
    bridge = bridge.with_overrides(encoder=replace(bridge.encoder, noise_counts=noise_counts))
    return Session(cfg, bridge, faults=faults, time_scale=None, max_simulated_s=seconds, max_holes=1)


def _first_fault(result, after=0.0):
    return next((e for e in result.events if e.source == "daemon" and e.fault_code != "NONE" and e.t >= after), None)


def _assert_safe_after(session, t):
    """Every command the nodes accepted after t, until the panel resets: zero rate (the daemon
    sends enable off)."""
    reset_t = t + session.panel.fault_wait_s
    after = [c.rates for c in session.bridge.cycles if t + 0.15 < c.t < reset_t]
    assert after, "no cycles after the fault"
    assert np.all(np.array(after) == 0.0)
    assert not any(node.enabled for node in session.bridge.nodes.logic)


@pytest.mark.parametrize("fault, code, joint, within_s", [
    (Fault(AT, "node_silent", joint=5), "FEEDBACK_SILENT", 5, 0.2),
    (Fault(AT, "frozen_counter", joint=2), "FEEDBACK_FROZEN_COUNTER", 2, 0.2),
    (Fault(AT, "bad_crc", joint=7), "FEEDBACK_BAD_CRC", 7, 0.2),
    # 300 ms window while commanded; the motion check may see it first (the joint was moving steadily)
    (Fault(AT, "stale_position", joint=3), ("STALE_POSITION", "MOTION_DISAGREES"), 3, 0.5),
    (Fault(AT, "noise_burst", joint=1, noise=0.05), "FEEDBACK_JUMP", 1, 0.2),
    (Fault(AT, "encoder_drift", joint=4, drift_per_s=1.0), "FEEDBACK_JUMP", 4, 0.2),  # faster than any joint
    (Fault(AT, "encoder_drift", joint=5, drift_per_s=0.2), "MOTION_DISAGREES", 5, 2.0),  # slower: against the command
    (Fault(AT, "delay", joint=6, delay_ms=120), "FEEDBACK_SILENT", 6, 0.2),  # the gap before late frames arrive
])
def test_fault_kind_gives_the_spec_reaction(fault, code, joint, within_s):
    session = _session([fault], AT + within_s + 1.0)
    result = session.run()
    first = _first_fault(result)
    assert first is not None, [e.to_dict() for e in result.events]
    assert first.fault_code in ((code,) if isinstance(code, str) else code), first.to_dict()
    assert f"joint {joint} " in first.reason
    assert AT <= first.t <= AT + within_s + 0.1, first.to_dict()
    assert any(e.state == "FAULT" for e in result.events if e.t >= AT)
    _assert_safe_after(session, first.t)
    # The injected fault is in the events too, before the daemon's reaction.
    injected = [e for e in result.events if e.source == "bridge" and fault.kind in e.reason]
    assert injected and injected[0].t <= first.t


@pytest.mark.parametrize("noise_counts", [0, 1])
def test_a_stuck_joint_faults_with_or_without_encoder_noise(noise_counts):
    """A stuck joint's encoder shows no motion while the daemon commands it. The stale-position
    check asks for an unchanged reading (noise-free); the motion check compares the motion with
    the rates sent, so it sees the stuck joint through the bridge's ±1 count of noise too."""
    session = _session([Fault(AT, "stuck_joint", joint=3)], AT + 1.5, noise_counts=noise_counts)
    result = session.run()
    first = _first_fault(result)
    assert first is not None and first.fault_code in ("STALE_POSITION", "MOTION_DISAGREES") and "joint 3 " in first.reason
    assert AT <= first.t <= AT + 0.6
    _assert_safe_after(session, first.t)


def test_bus_flood_is_ignored_and_the_hole_still_aligns():
    flood = Fault(AT, "bus_flood", duration_s=3.0, rate_hz=3000)
    session = _session([flood], 60.0)
    result = session.run()
    assert session.bridge.nodes.stats["flood_sent"] >= 8000
    assert _first_fault(result) is None, [e.to_dict() for e in result.events if e.fault_code != "NONE"]
    assert result.finished and session.panel.visits[0].aligned


def test_fault_then_reset_then_the_hole_is_finished():
    """A 0.5 s silent node: FAULT, the panel resets once feedback is healthy, seeks again, aligns."""
    session = _session([Fault(AT, "node_silent", joint=8, duration_s=0.5)], 80.0)
    result = session.run()
    states = [e.state for e in result.events if e.source == "daemon"]
    assert "FAULT" in states and states.index("FAULT") < len(states) - states[::-1].index("ALIGNED") - 1
    visit = session.panel.visits[0]
    assert visit.aligned and visit.resets >= 1 and visit.faults[0].startswith("FEEDBACK_SILENT")


def test_nodes_stop_when_the_daemon_dies():
    """The daemon stops mid-seek without a word (killed: no safe frames): 300 ms after its last
    command every node stops its joint and reports comm-lost, and the joints come to rest."""
    session = _session([], 10.0)
    daemon, bridge, panel = session.daemon, session.bridge, session.panel
    daemon.open()
    for _ in range(30):  # 3 s of seeking in lock step
        for _ in range(10):
            bridge.tick()
            panel.poll(bridge.t)
        session.clock.sleep_until(bridge.t)
        daemon.step()
    assert daemon.state.name == "SEEKING"
    assert np.any(np.abs(bridge.plant.q_dot) > 0.2 * bridge.model.a_max)
    t_dead = bridge.t  # the last command arrived at the start of the next tick
    for _ in range(32):  # the bridge alone from now on
        bridge.tick()
    assert bridge.node_status() == [NodeStatus.COMM_LOST_STOP] * 8
    lost = [t for t, text in bridge.events if "comm-lost" in text]
    assert len(lost) == 8 and all(t_dead + 0.3 <= t <= t_dead + 0.32 for t in lost), lost
    for _ in range(150):
        bridge.tick()
    assert np.all(np.abs(bridge.plant.q_dot) < 0.005 * bridge.model.a_max)
    daemon.bus.shutdown()
    bridge.close()


def test_bridge_refuses_a_daemon_on_another_time_scale():
    """Bridge at 4×, daemon at 1× on its own schedule: the bridge sees the daemon cycle every
    400 ms of its time, refuses (every node reports a fault, nothing moves) and says why."""
    import threading
    import time
    import uuid

    from boomd.daemon import Daemon
    from sim_bridge.bridge import Bridge

    bus = {"interface": "virtual", "channel": f"scale-{uuid.uuid4().hex[:8]}"}
    cfg = load_config()
    cfg.bus = dict(cfg.bus) | bus
    cfg.controller = "resolved-rate"
    cfg.logging["enabled"] = False
    cfg.systemd["notify"] = False
    cfg.timing["time_scale"] = 1.0
    daemon = Daemon(cfg)
    bridge = Bridge(load_bridge_config().with_overrides(time_scale=4.0, bus=bus)).start()
    runner = threading.Thread(target=daemon.run, kwargs={"install_signals": False}, daemon=True)
    runner.start()
    try:
        t_end = time.monotonic() + 15
        while bridge.mismatch is None and time.monotonic() < t_end:
            time.sleep(0.05)
    finally:
        daemon.request_stop()
        runner.join(timeout=10)
        bridge.close()
    assert bridge.mismatch is not None and "about 1×" in bridge.mismatch and "bridge runs at 4×" in bridge.mismatch
    assert bridge.node_status() == [NodeStatus.FAULT] * 8
    assert any("time scale mismatch" in text for _, text in bridge.events)
