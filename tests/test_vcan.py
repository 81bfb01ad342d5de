"""The CAN protocol over real SocketCAN (vcan0), between separate processes.

These run where a vcan interface exists: inside User-Mode Linux in CI (`./scripts/test` runs
them there after the main suite, SPEC §10), or on a host with `modprobe vcan`. Elsewhere they
are skipped (tests/vcan_support.py). The in-process `virtual` bus tests elsewhere cannot show
what these do: frames crossing the kernel between processes, kernel receive filters, and the
socketcan backend's timestamps.
"""

import math
import subprocess
import sys
import textwrap
import time

import can
import pytest

from boomd.can import Codec, FeedbackFrame, NodeStatus, OperatorCommand, open_bus

pytestmark = pytest.mark.vcan

# A stand-in for the eight joint nodes, in its own process: it decodes each rate command
# through the codec and answers with that joint's feedback, position = commanded rate × 1 s
# and the command's alive counter, so the parent can check both directions.
JOINT_NODES = textwrap.dedent("""
    import sys
    from boomd.can import CommandFrame, Codec, NodeStatus, open_bus

    codec = Codec()
    bus = open_bus({"interface": "socketcan", "channel": sys.argv[1]}, codec.can_filters())
    print("ready", flush=True)
    answered = set()
    while len(answered) < 8:
        msg = bus.recv(timeout=20)
        if msg is None:
            sys.exit(f"joint nodes: no rate command after {sorted(answered)}")
        frame = codec.decode(msg)
        if isinstance(frame, CommandFrame) and frame.enable:
            bus.send(codec.encode_feedback(frame.joint, position=frame.rate, velocity=frame.rate,
                                           status=NodeStatus.OK, counter=frame.counter))
            answered.add(frame.joint)
    bus.shutdown()
""")


def _start(script, *args):
    proc = subprocess.Popen([sys.executable, "-c", script, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"helper process did not start: {line!r} {err}")
    return proc


def test_rate_commands_and_feedback_cross_processes_through_the_dbc(model, vcan_channel):
    codec = Codec(model=model)
    bus = open_bus({"interface": "socketcan", "channel": vcan_channel}, codec.can_filters())
    nodes = _start(JOINT_NODES, vcan_channel)
    try:
        rates = [(-1) ** j * 0.5 * float(model.a_max[j]) for j in range(8)]
        sent = {}
        for j, rate in enumerate(rates):
            msg = codec.encode_command(j, rate, enable=True, counter=j + 3)
            sent[j] = codec.decode(msg).rate  # what the wire carries (quantised)
            bus.send(msg)
        feedback = {}
        deadline = time.monotonic() + 20
        while len(feedback) < 8 and time.monotonic() < deadline:
            msg = bus.recv(timeout=1)
            if msg is None:
                continue
            assert msg.channel == vcan_channel
            frame = codec.decode(msg)  # raises E2EError on a bad CRC
            if isinstance(frame, FeedbackFrame):
                feedback[frame.joint] = frame
        assert nodes.wait(timeout=20) == 0, nodes.stderr.read()
    finally:
        if nodes.poll() is None:
            nodes.kill()
            nodes.wait()
        bus.shutdown()
    assert sorted(feedback) == list(range(8))
    for j, frame in feedback.items():
        assert frame.status == NodeStatus.OK
        assert frame.counter == j + 3
        assert math.isclose(frame.position, sent[j], abs_tol=codec.resolution(j)), (j, frame, sent[j])
        assert abs(sent[j] - rates[j]) <= codec.rate_resolution(j)


def test_kernel_receive_filters_keep_foreign_ids_away(vcan_bus):
    """The daemon installs the DBC's ids as filters (boomd.can.open_bus); on socketcan the
    kernel applies them, so a flood of foreign ids never reaches the daemon's socket."""
    codec = Codec()
    daemon = vcan_bus(can_filters=codec.can_filters())
    monitor = vcan_bus()
    sender = vcan_bus()
    foreign_id = 0x7F0
    assert codec.kind(foreign_id) is None
    for _ in range(20):
        sender.send(can.Message(arbitration_id=foreign_id, data=bytes(8), is_extended_id=False))
    sender.send(codec.encode_operator(OperatorCommand.SEEK, 7, counter=1))

    got = daemon.recv(timeout=5)
    assert got is not None and got.arbitration_id == codec.OPERATOR_ID
    assert codec.decode(got).hole_index == 7
    assert daemon.recv(timeout=0.2) is None
    # The foreign frames were on the bus: an unfiltered socket sees all 21.
    seen = [monitor.recv(timeout=5) for _ in range(21)]
    assert [m.arbitration_id for m in seen] == [foreign_id] * 20 + [codec.OPERATOR_ID]


def test_socketcan_timestamps_are_wall_clock(vcan_bus):
    """SPEC §6: python-can's socketcan timestamps are wall-clock time, not the monotonic clock
    the daemon schedules on; code that ages feedback must not mix the two."""
    rx, tx = vcan_bus(), vcan_bus()
    before = time.time()
    tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
    msg = rx.recv(timeout=5)
    after = time.time()
    assert msg is not None
    assert before - 0.5 <= msg.timestamp <= after + 0.5
