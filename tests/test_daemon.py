"""The daemon on python-can's virtual bus with the sim bridge's joint nodes (their fault kinds),
stepped on a manual clock."""

import math
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from boomd.can import Codec, FaultCode, OperatorCommand
from boomd.clock import ScaledClock
from daemon_harness import BridgeNodes, Rig, config_dict, near_plan, sigterm_run, udp_bus
from sim_bridge.faults import KINDS

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def rig(tmp_path, model):
    r = Rig(tmp_path, model)
    yield r
    r.close()


def assert_safe_since(rig, t):
    cmds = rig.commands_since(t)
    assert cmds, "no command frames after the fault"
    assert all(rate == 0.0 and not enable for _, _, rate, enable in cmds), \
        [c for c in cmds if c[2] != 0.0 or c[3]][:3]


def seeking(rig, hole=1, cycles=8):
    """Bring the rig to SEEKING toward a far hole, joints moving."""
    rig.open()
    rig.until("IDLE", 5)
    rig.operator(OperatorCommand.SEEK, hole)
    rig.cycle(cycles)
    assert rig.daemon.state.name == "SEEKING"
    assert np.any(np.abs(rig.nodes.v) > 0.0)


def test_every_state_transition(rig):
    d = rig.daemon
    assert d.state.name == "STARTUP"
    rig.open()
    assert d.state.name == "WAITING"
    rig.cycle(3, nodes=False)  # nodes silent: keeps waiting, commands are safe
    assert d.state.name == "WAITING"
    assert all(rate == 0.0 and not en for _, _, rate, en in rig.commands_since(0.0))
    assert rig.until("IDLE", 3) <= 2
    # IDLE → SEEKING → ALIGNED → IDLE
    rig.operator(OperatorCommand.SEEK, 0)
    rig.cycle()
    assert d.state.name == "SEEKING" and d.hole_index == 0
    t_seek = rig.nodes.t
    rig.until("ALIGNED", 300)
    assert any(en for _, _, _, en in rig.commands_since(t_seek))
    rec = d.last_record
    a = rig.config.alignment
    assert math.dist(rec["delta_current_mm"], [0, 0, 0]) <= a["precision_collar_mm"]
    assert math.dist(rec["delta_preview_mm"], [0, 0, 0]) <= a["precision_toe_mm"]
    # ALIGNED → SEEKING (a new seek), SEEKING → IDLE (stop while moving)
    rig.operator(OperatorCommand.SEEK, 1)
    rig.cycle(3)
    assert d.state.name == "SEEKING" and d.hole_index == 1
    rig.operator(OperatorCommand.STOP)
    rig.cycle()
    assert d.state.name == "IDLE"
    after_stop = rig.commands_since(rig.nodes.t)  # the frames of the cycle that took the stop
    assert len(after_stop) == 8 and all(rate == 0.0 and not en for _, _, rate, en in after_stop)
    # ALIGNED → IDLE (stop when aligned)
    rig.operator(OperatorCommand.SEEK, 0)
    rig.until("ALIGNED", 300)
    rig.operator(OperatorCommand.STOP)
    rig.cycle()
    assert d.state.name == "IDLE"
    # IDLE → ESTOP → (reset) IDLE
    rig.operator(OperatorCommand.ESTOP)
    rig.cycle()
    assert d.state.name == "ESTOP"
    rig.operator(OperatorCommand.SEEK, 0)
    rig.cycle()
    assert d.state.name == "ESTOP"  # seek refused
    rig.operator(OperatorCommand.RESET)
    rig.cycle()
    assert d.state.name == "IDLE"
    # IDLE → FAULT → (reset) IDLE
    rig.nodes.inject(4, "node_silent")
    rig.cycle(2)
    assert d.state.name == "FAULT" and d.fault_code == FaultCode.FEEDBACK_SILENT and d.fault_joint == 5
    rig.nodes.clear()
    rig.cycle(2)
    assert d.state.name == "FAULT"  # latched
    rig.operator(OperatorCommand.RESET)
    rig.cycle()
    assert d.state.name == "IDLE" and d.fault_code == FaultCode.NONE
    # → SHUTDOWN: zero rates, enable off
    t = rig.nodes.t
    d.shutdown("test")
    assert d.state.name == "SHUTDOWN"
    cmds = rig.commands_since(t)
    assert len({c[1] for c in cmds}) == 8 and all(c[2] == 0.0 and not c[3] for c in cmds)


# The bridge's kinds that fault within two cycles, with their keys; the daemon's code for each is
# the one in sim_bridge.faults.KINDS (the one table of the vocabulary).
FAULT_CASES = [
    ("node_silent", {}),
    ("bad_crc", {}),
    ("frozen_counter", {}),
    ("counter_skip", {"skip": 5}),
    ("second_sender", {"offset": 0.2}),
    ("position_jump", {"offset": "jump"}),  # 50 mm or 0.05 rad
    ("overspeed", {}),  # a speed no joint can reach: implausible too
    ("out_of_range", {}),
    ("node_fault", {}),
]


@pytest.mark.parametrize("kind,args", FAULT_CASES, ids=[c[0] for c in FAULT_CASES])
@pytest.mark.parametrize("joint", [0, 2])
def test_feedback_fault_within_two_cycles(rig, model, kind, args, joint):
    code = FaultCode[KINDS[kind][2]]
    seeking(rig)
    t_fault = rig.nodes.t
    jump = 50.0 if model.prismatic[joint] else 0.05
    rig.nodes.inject(joint, kind, **{k: jump if v == "jump" else v for k, v in args.items()})
    states = [rig.cycle()["state"] for _ in range(2)]
    assert "FAULT" in states, states
    d = rig.daemon
    assert d.fault_code == code and d.fault_joint == joint + 1, d.fault_reason
    first_fault_cycle = rig.records[-2:][states.index("FAULT")]
    assert first_fault_cycle["limited_output"] == [0.0] * 8 and not first_fault_cycle["enable"]
    rig.cycle(3)
    # every command frame sent after the cycle that saw the fault: zero rate, enable off
    t_seen = t_fault + rig.dt * (states.index("FAULT") + 1)
    assert_safe_since(rig, t_seen)


def test_a_slow_drift_against_the_command_faults_well_before_30_s(rig, model):
    """Issue 11: an encoder drift of 0.02 rad/s on joint 2 (a quarter of its a_max) while the
    daemon seeks: once every rate that can act on the motion window is known (enable on for a
    window plus the valve's memory), MOTION_DISAGREES; before, nothing for 30 s."""
    seeking(rig)
    t0 = rig.nodes.t
    rig.nodes.inject(1, "encoder_drift", drift_per_s=0.02)
    p = rig.daemon.feedback_params
    for _ in range(int(30.0 / rig.dt)):
        if rig.cycle()["state"] == "FAULT":
            break
    d = rig.daemon
    assert d.fault_code == FaultCode.MOTION_DISAGREES and d.fault_joint == 2, d.fault_reason
    assert rig.nodes.t - t0 <= p.motion_window_s + 1.0, rig.nodes.t - t0


class SlowController:
    """One joint at a steady fraction of its a_max, the others still."""
    name = "slow"

    def __init__(self, model, joint, fraction):
        self.rates = np.zeros(model.n_joints)
        self.rates[joint] = fraction * model.a_max[joint]

    def reset(self, q, hole):
        pass

    def command(self, q, hole, pose=None, previous=None):
        return self.rates.copy()

    def describe(self):
        return {"name": self.name}


@pytest.mark.parametrize("kind", ["stuck_joint", "stale_position"])
def test_a_stuck_or_stale_joint_commanded_below_the_stale_fraction_faults(tmp_path, model, kind):
    """Issue 11: commanded below stale_rate_fraction · a_max (10 %), a stuck joint (its encoder
    still flickering by ±1 count) or a frozen reading went unnoticed. The motion check sees it."""
    r = Rig(tmp_path, model, encoder={"noise_counts": 1})
    try:
        r.open()
        r.until("IDLE", 5)
        j, fraction = 3, 0.1
        assert fraction < r.config.feedback["stale_rate_fraction"]
        r.daemon.controller = SlowController(model, j, fraction)
        r.operator(OperatorCommand.SEEK, 1)
        r.cycle(30)  # moving steadily at 10 %
        assert r.daemon.state.name == "SEEKING", r.daemon.fault_reason
        r.nodes.inject(j, kind)
        for _ in range(50):
            if r.cycle()["state"] == "FAULT":
                break
        assert r.daemon.fault_code == FaultCode.MOTION_DISAGREES and r.daemon.fault_joint == j + 1, \
            r.daemon.fault_reason
        assert "stale or stuck" in r.daemon.fault_reason
    finally:
        r.close()


@pytest.mark.parametrize("delay_ms, code", [(30, None), (150, FaultCode.FEEDBACK_SILENT)])
def test_a_feedback_delay_is_seen_only_as_the_gap_when_it_begins(rig, delay_ms, code):
    """Frames carry no send time: a delay on every node shows only as the gap before its first
    late frame. Longer than feedback.max_age_ms (here on the manual clock, which stamps frames
    with the cycle that reads them: a whole cycle without frames): FEEDBACK_SILENT. Shorter,
    nothing to see: the daemon goes on (docs/daemon.md, Faults)."""
    assert (delay_ms > rig.config.feedback["max_age_ms"]) == (code is not None)
    seeking(rig)
    rig.nodes.inject(None, "delay", delay_ms=delay_ms)
    states = [rig.cycle()["state"] for _ in range(20)]
    if code is None:
        assert "FAULT" not in states, rig.daemon.fault_reason
    else:
        assert states.index("FAULT") <= 1 and rig.daemon.fault_code == code, rig.daemon.fault_reason


def test_stale_feedback_frames_arrive_but_none_valid(tmp_path, model):
    """SPEC §7.5: the last valid frame older than max_age → FAULT, even with frames arriving."""
    r = Rig(tmp_path, model, feedback={"max_bad_in_row": 100, "max_bad_in_window": 10000})
    try:
        seeking(r)
        t = r.nodes.t
        r.nodes.inject(3, "bad_crc")
        states = [r.cycle()["state"] for _ in range(2)]
        assert "FAULT" in states and r.daemon.fault_code == FaultCode.FEEDBACK_STALE, r.daemon.fault_reason
        r.cycle(2)
        assert_safe_since(r, t + 2 * r.dt)
    finally:
        r.close()


@pytest.mark.parametrize("kind, noise_counts, cycles", [("stale_position", 0, 2), ("stuck_joint", 1, 3)])
def test_stale_position_while_commanded(tmp_path, model, kind, noise_counts, cycles):
    """A node that keeps sending a frozen encoder value while its joint is driven; a stuck joint
    whose encoder still flickers by ±1 count is stale all the same."""
    r = Rig(tmp_path, model, feedback={"stale_position_ms": 100}, encoder={"noise_counts": noise_counts})
    try:
        seeking(r, cycles=10)
        moving = [j for j in range(8) if abs(r.daemon.u_prev[j]) >= 0.25 * model.a_max[j]]
        assert moving
        j = moving[0]
        r.nodes.inject(j, kind)
        states = [r.cycle()["state"] for _ in range(cycles)]
        assert "FAULT" in states and r.daemon.fault_code == FaultCode.STALE_POSITION, r.daemon.fault_reason
        assert r.daemon.fault_joint == j + 1
    finally:
        r.close()


def test_aligned_only_when_settled(tmp_path, model):
    """Within tolerance is not enough: the sent rates must have settled, or the boom coasts on."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    # resolved-rate alone (its rates never reach exactly zero while seeking; the finish stage's do, once done)
    never = Rig(tmp_path / "a", model, alignment={"still_fraction": 0.0}, finish={"enabled": False})
    try:
        never.open()
        never.until("IDLE", 5)
        never.operator(OperatorCommand.SEEK, 0)
        never.cycle(300)
        assert never.daemon.state.name == "SEEKING"  # rates never reach exactly zero while seeking
        a = never.config.alignment
        rec = never.daemon.last_record
        assert math.dist(rec["delta_current_mm"], [0, 0, 0]) <= a["precision_collar_mm"]
        assert math.dist(rec["delta_preview_mm"], [0, 0, 0]) <= a["precision_toe_mm"]
    finally:
        never.close()
    r = Rig(tmp_path / "b", model)
    try:
        r.open()
        r.until("IDLE", 5)
        r.operator(OperatorCommand.SEEK, 0)
        rates = []
        r.daemon.on_cycle = lambda rec: rates.append(rec["limited_output"])
        r.until("ALIGNED", 300)
        hold = r.config.alignment["hold_cycles"]
        frac = r.config.alignment["still_fraction"]
        assert np.all(np.abs(np.array(rates[-hold:])) <= frac * model.a_max + 1e-12)
    finally:
        r.close()


def test_drift_out_of_tolerance_seeks_again(rig, model):
    rig.open()
    rig.until("IDLE", 5)
    rig.operator(OperatorCommand.SEEK, 0)
    rig.until("ALIGNED", 300)
    telescope = 2
    for _ in range(1000):  # the boom creeps 0.025 mm a cycle: within the motion check's noise allowance
        rig.nodes.nudge(telescope, 0.025)
        rig.cycle()
        if rig.daemon.state.name != "ALIGNED":
            break
    assert rig.daemon.state.name == "SEEKING", rig.daemon.fault_reason
    assert rig.daemon.hole_index == 0
    rig.until("ALIGNED", 300)  # and it aligns again


def test_a_node_at_rest_is_not_stale(rig):
    rig.open()
    rig.until("IDLE", 5)
    rig.cycle(20)  # positions never change at rest: no fault
    assert rig.daemon.state.name == "IDLE"


def test_reset_only_with_healthy_feedback(rig):
    seeking(rig)
    rig.nodes.inject(6, "bad_crc")
    rig.cycle(2)
    assert rig.daemon.state.name == "FAULT"
    rig.operator(OperatorCommand.RESET)
    rig.cycle()
    assert rig.daemon.state.name == "FAULT"  # the node still sends bad frames
    rig.nodes.clear()
    rig.cycle()
    rig.operator(OperatorCommand.RESET)
    rig.cycle()
    assert rig.daemon.state.name == "FAULT"  # its bad frames of the last bad_window_ms still count
    rig.cycle(int(round(rig.daemon.feedback_params.bad_window_s / rig.dt)))
    rig.operator(OperatorCommand.RESET)
    rig.cycle()
    assert rig.daemon.state.name == "IDLE"
    # and from IDLE the boom can seek again
    rig.operator(OperatorCommand.SEEK, 1)
    rig.cycle(2)
    assert rig.daemon.state.name == "SEEKING"


def test_emergency_stop_while_seeking(rig):
    seeking(rig)
    t = rig.nodes.t
    rig.operator(OperatorCommand.ESTOP)
    rec = rig.cycle()
    assert rec["state"] == "ESTOP" and rec["limited_output"] == [0.0] * 8 and not rec["enable"]
    rig.cycle(3)
    assert_safe_since(rig, t + rig.dt)  # frames sent from the ESTOP cycle on
    rig.nodes.inject(1, "node_silent")
    rig.cycle(2)
    assert rig.daemon.state.name == "ESTOP"  # a fault does not replace the emergency stop
    rig.operator(OperatorCommand.RESET)
    rig.cycle()
    assert rig.daemon.state.name == "ESTOP"  # not healthy
    rig.nodes.clear()
    rig.cycle()
    rig.operator(OperatorCommand.RESET)
    rig.cycle()
    assert rig.daemon.state.name == "IDLE"


def test_seek_of_a_hole_not_in_the_plan_is_refused(rig):
    rig.open()
    rig.until("IDLE", 5)
    rig.operator(OperatorCommand.SEEK, 7)
    rig.cycle()
    assert rig.daemon.state.name == "IDLE"


def test_bad_operator_frame_is_dropped(rig):
    rig.open()
    rig.until("IDLE", 5)
    msg = rig.codec.encode_operator(OperatorCommand.SEEK, 0, 5)
    bad = bytearray(msg.data)
    bad[2] ^= 1
    rig.panel_bus.send(can.Message(arbitration_id=msg.arbitration_id, data=bad, is_extended_id=False))
    rig.cycle()
    assert rig.daemon.state.name == "IDLE" and rig.daemon.stats.drops["operator_bad"] == 1


class NaNController:
    name = "nan"

    def reset(self, q, hole):
        pass

    def command(self, q, hole, pose=None, previous=None):
        return np.full(8, np.nan)

    def describe(self):
        return {"name": self.name}


def test_non_finite_controller_output_faults(rig):
    rig.open()
    rig.until("IDLE", 5)
    rig.daemon.controller = NaNController()
    rig.operator(OperatorCommand.SEEK, 1)
    rec = rig.cycle()
    assert rec["state"] == "FAULT" and rig.daemon.fault_code == FaultCode.CONTROLLER_NONFINITE
    assert rec["limited_output"] == [0.0] * 8 and not rec["enable"]


def test_comm_lost_node_while_seeking_faults(rig):
    seeking(rig)
    rig.nodes.logic[5].comm_lost = True  # the node stopped itself
    states = [rig.cycle()["state"] for _ in range(5)]
    assert "FAULT" in states and rig.daemon.fault_code == FaultCode.NODE_COMM_LOST


def test_seeking_respects_the_limit_layer(rig, model):
    seeking(rig, cycles=30)
    out = np.array([r["limited_output"] for r in rig.records if r["enable"]])
    assert np.all(np.abs(out) <= model.a_max * (1 + 1e-12))
    assert np.all(np.abs(np.diff(out, axis=0)) <= rig.daemon.limit_params.accel * rig.dt * (1 + 1e-9) + 1e-12)


def test_overruns_are_counted_and_skipped(tmp_path, model):
    """A cycle that takes 3.5 periods: the missed deadlines are skipped, never caught up."""
    r = Rig(tmp_path, model)
    try:
        r.open()
        starts = []

        def on_cycle(rec):
            starts.append(rec["t"])
            r.nodes.advance(r.dt)
            if rec["cycle"] == 5:
                r.clock.advance(3.5 * r.dt)

        r.daemon.on_cycle = on_cycle
        r.daemon.run(max_cycles=10, install_signals=False)
        assert r.daemon.stats.overruns == 3 and r.daemon.stats.cycles == 10
        gaps = np.round(np.diff(starts) / r.dt, 6)
        assert gaps.tolist() == [1, 1, 1, 1, 4, 1, 1, 1, 1]  # on the grid, no burst after the stall
    finally:
        r.close()


def test_sigterm_sends_the_safe_frames_before_exit(tmp_path, model):
    """The daemon as a subprocess (python-can udp_multicast bus across processes): seeking,
    SIGTERM → zero rates with enable off on every joint, the log closed, exit 0."""
    pytest.importorskip("msgpack")
    sigterm_run(tmp_path, model, udp_bus())


def test_operator_client_commands(tmp_path, model, capsys):
    """`boomd seek/estop/reset/stop/status` against a running daemon (threads, one virtual bus)."""
    import threading

    from boomd.cli import main
    from boomd.config import load_config
    from boomd.daemon import Daemon
    from boomd.notify import Notifier

    channel = f"op-{uuid.uuid4().hex[:6]}"
    cfg = tmp_path / "boomd.yaml"
    cfg.write_text(yaml.safe_dump(config_dict(bus={"interface": "virtual", "channel": channel},
                                              plan=str(near_plan(tmp_path, model)),
                                              feedback={"max_age_ms": 1000, "stale_position_ms": 10000},
                                              logging={"enabled": False, "dir": str(tmp_path)})))
    clock = ScaledClock(1.0)  # real time: the nodes' 300 ms comm-lost timeout must survive a loaded machine
    daemon = Daemon(load_config(cfg), clock=clock, notifier=Notifier(enabled=False))
    codec = Codec(model=model)
    node_bus = can.Bus(interface="virtual", channel=channel)
    nodes = BridgeNodes(node_bus, codec, model, time_scale=1.0)
    daemon.open()
    thread = threading.Thread(target=daemon.run, kwargs={"install_signals": False}, daemon=True)
    nodes.start()
    thread.start()
    try:
        end = time.monotonic() + 10
        while daemon.state.name != "IDLE" and time.monotonic() < end:
            time.sleep(0.02)

        def client(*argv):
            rc = main([*argv, "--config", str(cfg)])
            return rc, capsys.readouterr()

        rc, out = client("seek", "F2")
        assert rc == 0 and out.out.startswith("SEEKING hole 1"), out
        rc, out = client("status")
        assert rc == 0 and "SEEKING hole 1" in out.out
        rc, out = client("estop")
        assert rc == 0 and out.out.startswith("ESTOP"), out
        rc, out = client("reset")
        assert rc == 0 and out.out.startswith("IDLE"), out
        rc, out = client("seek", "--index", "0")
        assert rc == 0 and out.out.startswith("SEEKING hole 0")
        rc, out = client("stop")
        assert rc == 0 and out.out.startswith("IDLE")
        rc, out = client("seek", "NOPE")
        assert rc == 2 and "no hole 'NOPE'" in out.err
    finally:
        daemon.request_stop()
        thread.join(timeout=5)
        nodes.stop()
        node_bus.shutdown()
    assert daemon.state.name == "SHUTDOWN"


def test_sched_fifo_when_configured(tmp_path):
    """timing.sched_fifo: applied when permitted, else a warning; the run goes on either way."""
    cfg = tmp_path / "boomd.yaml"
    cfg.write_text(yaml.safe_dump(config_dict(bus={"interface": "virtual", "channel": f"rt-{uuid.uuid4().hex[:6]}"},
                                              timing={"sched_fifo": True, "sched_priority": 10},
                                              logging={"dir": str(tmp_path / "logs")})))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.run([sys.executable, "-m", "boomd", "run", "--config", str(cfg), "--max-cycles", "3"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    from boomd.mcaplog import read_log

    events = [m["message"] for m in read_log(next((tmp_path / "logs").glob("*.mcap"))).topic("/boomd/log")]
    assert any(e.startswith("SCHED_FIFO priority 10") or "SCHED_FIFO not permitted" in e for e in events), events


def test_bus_off_error_frame_faults(rig):
    rig.open()
    rig.until("IDLE", 5)
    rig.panel_bus.send(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)))
    rec = rig.cycle()
    assert rec["state"] == "FAULT" and rig.daemon.fault_code == FaultCode.BUS_ERROR, rig.daemon.fault_reason
    assert rig.daemon.stats.drops["error_frames"] == 1


class PushController:
    """Adversarial: every joint at full speed toward one end, flipping now and then, huge values."""
    name = "push"

    def __init__(self):
        self.k = 0

    def reset(self, q, hole):
        pass

    def command(self, q, hole, pose=None, previous=None):
        self.k += 1
        sign = 1.0 if (self.k // 40) % 2 == 0 else -1.0
        return np.full(8, sign * 1e9)

    def describe(self):
        return {"name": self.name}


def test_end_to_end_an_adversarial_controller_never_reaches_an_end_stop(tmp_path, model):
    """Nodes with a valve lag start 5 % of the range from a limit; a controller pushes all joints
    into the limits for 40 cycles, then into the others: the daemon's braking stops every joint
    inside its range every time (the nodes' end stops are never touched)."""
    span = model.q_max - model.q_min
    q0 = model.q_max - 0.05 * span
    r = Rig(tmp_path, model, q0=q0, valve={"lag_s": 0.12})
    try:
        r.open()
        r.until("IDLE", 5)
        r.daemon.controller = PushController()
        r.operator(OperatorCommand.SEEK, 1)
        lo, hi = np.inf * np.ones(8), -np.inf * np.ones(8)
        for _ in range(120):
            r.cycle()
            assert r.daemon.state.name == "SEEKING", r.daemon.fault_reason
            lo, hi = np.minimum(lo, r.nodes.q), np.maximum(hi, r.nodes.q)
        inside = 1e-6 * np.maximum(1.0, np.abs(model.q_max))
        assert np.all(hi < model.q_max - inside), (model.q_max - hi)
        assert np.all(hi > model.q_max - 0.02 * span)  # it did go all the way up to the braking margin
        out = np.array([rec["limited_output"] for rec in r.records if rec["enable"]])
        assert np.all(np.abs(out) <= model.a_max * (1 + 1e-12))
    finally:
        r.close()


def test_a_flood_of_foreign_frames_cannot_hold_the_cycle(rig, monkeypatch):
    """A flood larger than the per-cycle read cap is read over several cycles instead of holding
    one; the feedback stuck behind it is missed, which is a FAULT (safe), and once the flood is
    gone a reset brings the daemon back."""
    import boomd.daemon as daemon_module

    monkeypatch.setattr(daemon_module, "MAX_FRAMES_PER_CYCLE", 500)
    rig.open()
    rig.until("IDLE", 5)
    junk = can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)
    for _ in range(1500):
        rig.panel_bus.send(junk)
    states = [rig.cycle()["state"] for _ in range(3)]
    assert rig.daemon.stats.drops["rx_backlog"] >= 2
    assert "FAULT" in states and rig.daemon.fault_code == FaultCode.FEEDBACK_SILENT
    rig.cycle(3)  # the backlog drains
    rig.operator(OperatorCommand.RESET)
    rig.cycle()
    assert rig.daemon.state.name == "IDLE"


def test_waits_for_every_joint(rig):
    rig.nodes.inject(7, "node_silent")
    rig.open()
    rig.cycle(5)
    assert rig.daemon.state.name == "WAITING"  # seven of eight is not enough
    rig.operator(OperatorCommand.SEEK, 0)
    rig.cycle()
    assert rig.daemon.state.name == "WAITING"  # and a seek is refused meanwhile
    rig.nodes.clear()
    assert rig.until("IDLE", 3) <= 2


def test_a_full_collection_waits_for_wall_clock_slack(monkeypatch):
    """Cycle 6000 asks for a full garbage collection. At 20× (5 ms of wall time a period) it is
    put off; at 1× there are ~100 ms of slack and it runs."""
    import gc
    from types import SimpleNamespace

    from boomd.daemon import CycleSchedule, Stats

    collected = []
    monkeypatch.setattr(gc, "collect", lambda generation=2: collected.append(generation))
    for scale, expect_full in ((20.0, False), (1.0, True)):
        collected.clear()
        stats = Stats(cycles=5999)

        def cycle(late, stats=stats):
            stats.cycles += 1
            return False

        fake = SimpleNamespace(dt=0.1, clock=ScaledClock(scale), stats=stats, _cycle=cycle, _watchdog=lambda now: None)
        schedule = CycleSchedule(fake)
        schedule.serve()
        assert stats.overruns == 0 and 0 in collected
        assert (2 in collected) == expect_full, (scale, collected)


def test_the_controller_gets_the_cycles_pose(rig, model):
    """The daemon runs FK once a cycle (errors, log) and hands that pose to the controller."""
    from boomd.kinematics import forward

    seen = []

    class Recording(NaNController):
        def command(self, q, hole, pose=None, previous=None):
            seen.append((np.array(q), pose))
            return np.zeros(8)

    rig.open()
    rig.until("IDLE", 5)
    rig.daemon.controller = Recording()
    rig.operator(OperatorCommand.SEEK, 1)
    rig.cycle()
    rig.cycle()
    assert seen and all(pose is not None for _, pose in seen)
    q, pose = seen[-1]
    np.testing.assert_allclose(pose.frames, forward(model, q).frames)


def test_reset_after_a_frozen_encoder_waits_for_the_encoder_to_read(tmp_path, model):
    """Issue 11 (found by `boomd bench faults`): a frozen encoder looks like a joint at rest, so a reset
    with fresh, valid, in-range frames let the next seek drive that joint blind until the motion
    check fired again. The daemon now refuses the reset until the blamed joint's reading has changed."""
    r = Rig(tmp_path, model, feedback={"stale_position_ms": 100})
    try:
        seeking(r, cycles=10)
        j = next(j for j in range(8) if abs(r.daemon.u_prev[j]) >= 0.25 * model.a_max[j])
        r.nodes.inject(j, "stale_position")
        r.until("FAULT", 5)
        r.cycle(3)
        seen = []
        r.daemon.on_event = lambda *args: seen.append(str(args[-1]))
        r.operator(OperatorCommand.RESET)
        r.cycle(2)
        assert r.daemon.state.name == "FAULT"
        assert any("reset refused" in t and f"joint {j + 1}" in t and "encoder has not changed" in t for t in seen), seen
        r.nodes.clear(j)  # the encoder reads again ...
        r.nodes.nudge(j, 50 * r.daemon.feedback_params.resolution[j])  # ... and the joint is moved by hand
        r.cycle(2)
        r.operator(OperatorCommand.RESET)
        r.cycle(2)
        assert r.daemon.state.name == "IDLE", r.daemon.status_text()
    finally:
        r.close()


@pytest.mark.parametrize("trained, warned", [("per_joint", True), ("direction", False), (None, False), ("absent", True)])
def test_a_policy_trained_behind_another_slew_mode_is_warned_about(tmp_path, model, trained, warned):
    """A policy records the slew mode it trained behind (learn.bptt); the daemon says so at start
    when its own `limits.slew` differs. One that records null trained behind none (an RL trainer);
    a learn.bptt policy exported before the record (v7 and earlier: "absent") trained per joint."""
    import json

    from boomd.policy import resolve_policy_path

    arrays = dict(np.load(resolve_policy_path("default"), allow_pickle=False))
    meta = json.loads(str(arrays["metadata"]))
    if trained == "absent":
        assert meta["algo"] == "bptt"
        meta.pop("limits_slew", None)
    else:
        meta["limits_slew"] = trained
    arrays["metadata"] = np.array(json.dumps(meta))
    policy = tmp_path / "policy.npz"
    np.savez(policy, **arrays)
    r = Rig(tmp_path, model, controller=f"policy:{policy}", limits={"slew": "direction"})
    try:
        seen = []
        r.daemon.on_event = lambda *args: seen.append(str(args[-1]))
        r.open()
        said = [t for t in seen if "trained behind limits.slew" in t]
        assert bool(said) == warned, seen
        if warned:
            assert "per_joint" in said[0] and "slews direction" in said[0]
    finally:
        r.close()
