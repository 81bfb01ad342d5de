"""The codec: every frame of dbc/boom.dbc round-trips through cantools with E2E protection."""

import hashlib
import math
from pathlib import Path

import can
import numpy as np
import pytest

from boomd.can import (HOLE_NONE, Codec, CounterCheck, CounterMonitor, E2EError, NodeStatus, OperatorCommand,
                       packaged_dbc_path)
from boomd.errors import BoomdError

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def codec(model):
    return Codec(model=model)


def test_packaged_dbc_is_the_repository_file(codec):
    repo_dbc = REPO / "dbc" / "boom.dbc"
    assert hashlib.sha256(repo_dbc.read_bytes()).hexdigest() == codec.dbc_sha256
    assert packaged_dbc_path().resolve() == repo_dbc.resolve()


def test_ids_are_classic_and_safety_first(codec):
    ids = codec.ids
    assert all(fid < 0x800 for fid in ids)
    assert codec.OPERATOR_ID < min(codec.command_ids) < max(codec.command_ids) < min(codec.feedback_ids)
    assert max(codec.feedback_ids) < codec.STATUS_ID < codec.ERRORS_ID


def test_position_resolutions_are_the_spec(codec, model):
    for j in range(8):
        expected = 0.05 if model.prismatic[j] else 2 * math.pi / 2**18
        assert codec.resolution(j) == pytest.approx(expected, rel=1e-12)


def test_feedback_round_trip(codec, model, rng):
    for j in range(8):
        for _ in range(20):
            q = rng.uniform(model.q_min[j], model.q_max[j])
            v = rng.uniform(-model.a_max[j], model.a_max[j])
            msg = codec.encode_feedback(j, q, v, NodeStatus.COMM_LOST_STOP, 7)
            assert msg.arbitration_id == codec.feedback_ids[j] and not msg.is_extended_id and msg.dlc == 8
            f = codec.decode(msg)
            assert f.joint == j and f.status == NodeStatus.COMM_LOST_STOP and f.counter == 7
            assert abs(f.position - q) <= codec.resolution(j) / 2 + 1e-12
            assert abs(f.velocity - v) <= 0.01 * (1 if model.prismatic[j] else math.pi / 180)


def test_command_is_quantised_toward_zero(codec, model, rng):
    for j in range(8):
        for rate in rng.uniform(-model.a_max[j], model.a_max[j], 30):
            f = codec.decode(codec.encode_command(j, rate, True, 1))
            assert f.enable and abs(f.rate) <= abs(rate) and abs(f.rate - rate) < codec.rate_resolution(j) + 1e-12
        f = codec.decode(codec.encode_command(j, model.a_max[j], False, 2))
        assert not f.enable and f.rate == 0.0  # disabled frames carry zero


def test_status_errors_operator_round_trip(codec):
    s = codec.decode(codec.encode_status(3, 5, 2, 17, 70000, 12))
    assert (s.state, s.fault_code, s.fault_joint, s.hole_index, s.step_count, s.counter) == (3, 5, 2, 17, 70000 & 0xFFFF, 12)
    assert codec.decode(codec.encode_status(2, 0, 0, None, 0, 0)).hole_index == HOLE_NONE
    e = codec.decode(codec.encode_errors(12.34, float("inf"), 1))
    assert e.collar_error_mm == pytest.approx(12.34) and e.toe_error_mm > 1e5
    o = codec.decode(codec.encode_operator(OperatorCommand.SEEK, 41, 3))
    assert (o.command, o.hole_index, o.counter) == (OperatorCommand.SEEK, 41, 3)
    with pytest.raises(BoomdError, match="hole index"):
        codec.encode_operator(OperatorCommand.SEEK, 5000, 0)


def test_bad_crc_wrong_length_and_masquerade_are_refused(codec):
    msg = codec.encode_feedback(0, 0.1, 0.0, 0, 1)
    for byte in range(1, 8):
        bad = bytearray(msg.data)
        bad[byte] ^= 0x10
        with pytest.raises(E2EError, match="bad CRC"):
            codec.decode(can.Message(arbitration_id=msg.arbitration_id, data=bad, is_extended_id=False))
    with pytest.raises(E2EError, match="length"):
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:6], is_extended_id=False))
    # The same payload under another joint's id fails: the data ID is part of the CRC.
    with pytest.raises(E2EError):
        codec.decode(can.Message(arbitration_id=codec.feedback_ids[1], data=msg.data, is_extended_id=False))
    assert codec.decode(can.Message(arbitration_id=0x7FF, data=msg.data, is_extended_id=False)) is None


def test_counter_monitor():
    mon = CounterMonitor(max_delta=2)
    assert mon.check(14) == CounterCheck.INITIAL
    assert mon.check(15) == CounterCheck.OK
    assert mon.check(0) == CounterCheck.OK  # wraps
    assert mon.check(0) == CounterCheck.REPEATED
    assert mon.check(2) == CounterCheck.OK
    assert mon.check(9) == CounterCheck.WRONG_SEQUENCE


def test_model_that_disagrees_with_dbc_is_refused(model):
    import dataclasses
    swapped = dataclasses.replace(model, prismatic=np.roll(model.prismatic, 1))
    with pytest.raises(BoomdError, match="JointFeedback"):
        Codec(model=swapped)


def test_codec_round_trips_over_a_virtual_bus(codec):
    tx = can.Bus(interface="virtual", channel="test-codec")
    rx = can.Bus(interface="virtual", channel="test-codec", can_filters=codec.can_filters())
    try:
        tx.send(can.Message(arbitration_id=0x555, data=b"\0" * 8, is_extended_id=False))  # foreign: filtered
        tx.send(codec.encode_command(4, 0.05, True, 9))
        got = rx.recv(timeout=1.0)
        assert codec.decode(got).joint == 4
    finally:
        tx.shutdown()
        rx.shutdown()


def test_both_e2e_implementations_agree(codec, rng):
    """autosar-e2e (C) and cantools' autosar.end_to_end compute the same profile-2 CRC."""
    e2e = pytest.importorskip("e2e")
    from cantools.autosar.end_to_end import compute_profile2_crc

    for _ in range(300):
        data = bytearray(rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
        data_id = int(rng.integers(0, 256))
        ref = compute_profile2_crc(bytes(data), data_id)
        e2e.p02.e2e_p02_protect(data, bytes([data_id]) * 16, length=8, increment_counter=False)
        assert data[0] == ref
    assert codec.e2e_backend == "autosar-e2e"


def test_filters_cover_every_id_once_feedback_first(codec):
    """Software-filtering buses try filters in order: the feedback ids, most of the traffic, first."""
    ids = [f["can_id"] for f in codec.can_filters()]
    assert sorted(ids) == sorted(codec.ids) and len(set(ids)) == len(ids)
    assert ids[:8] == codec.feedback_ids


def test_frames_copy_as_independent_equal_messages(codec):
    """The virtual bus deep-copies every frame for each receiver: the copy must equal the frame and
    not share its payload."""
    import copy

    frame = codec.encode_feedback(2, 0.25, -0.01, NodeStatus.OK, 7)
    frame.timestamp = 123.5
    twin = copy.deepcopy(frame)
    assert twin.equals(frame, timestamp_delta=None) and twin.timestamp == 123.5 and isinstance(twin, can.Message)
    twin.data[0] ^= 0xFF
    assert twin.data != frame.data and codec.decode(frame).joint == 2


def test_protocol_enums_are_the_dbc_value_tables(codec):
    """NodeStatus, OperatorCommand, DaemonState and FaultCode are built from the DBC: each member is
    a label of its signal's value table (read here by cantools, straight from the file)."""
    import cantools

    from boomd.can.codec import ENUM_TABLES, PROTOCOL_ENUMS, enum_name

    db = cantools.database.load_file(str(REPO / "dbc" / "boom.dbc"))
    assert set(PROTOCOL_ENUMS) == set(ENUM_TABLES)
    for name, (messages, signal) in ENUM_TABLES.items():
        members = {int(m): m.name for m in PROTOCOL_ENUMS[name]}
        for message in messages:
            choices = db.get_message_by_name(message).get_signal_by_name(signal).choices
            assert members == {int(v): enum_name(str(label)) for v, label in choices.items()}, (message, signal)
    # The names the code uses come out of the DBC's labels.
    assert NodeStatus.COMM_LOST_STOP == 2 and OperatorCommand.ESTOP == 4
    assert (enum_name("CommLostStop"), enum_name("EStop"), enum_name("FEEDBACK_SILENT")) == \
        ("COMM_LOST_STOP", "ESTOP", "FEEDBACK_SILENT")


def test_a_dbc_whose_value_table_differs_is_refused(tmp_path):
    text = (REPO / "dbc" / "boom.dbc").read_text()
    changed = text.replace('6 "ESTOP" 7 "SHUTDOWN"', '6 "ESTOP" 7 "HALT"', 1)
    assert changed != text
    path = tmp_path / "boom.dbc"
    path.write_text(changed)
    with pytest.raises(BoomdError, match=r"BoomdStatus\.State value table .* differs from DaemonState"):
        Codec(path)
    Codec(REPO / "dbc" / "boom.dbc")  # the repository's own file loads


def test_fast_layouts_agree_with_cantools_on_every_message(codec, rng):
    """The codec's shift-and-mask layouts (its encode and decode, for speed) give cantools' own raw
    encoding and decoding of every message of the DBC, signed signals and random payloads included."""
    assert all(layout is not None for layout in codec._layouts.values())  # the DBC is all little-endian integers
    for m in codec.db.messages:
        layout = codec._layouts[m.frame_id]
        for _ in range(200):
            data = rng.integers(0, 256, m.length, dtype=np.uint8).tobytes()
            assert layout.decode(data) == m.decode(data, decode_choices=False, scaling=False), m.name
            raw = {s.name: int(rng.integers(-(1 << (s.length - 1)), 1 << (s.length - 1)) if s.is_signed
                               else rng.integers(0, 1 << s.length, dtype=np.uint64))
                   for s in m.signals}
            assert layout.encode(raw) == m.encode(raw, scaling=False, strict=False), (m.name, raw)


def test_fast_encoding_and_decoding_are_cantools(codec, model, rng):
    """Every encode_* and decode on the layouts gives the bytes and frames that going through cantools gives."""
    import dataclasses

    slow = Codec(model=model)
    slow._layouts = dict.fromkeys(slow._layouts)  # no layouts: every frame through cantools
    slow._feedback_fields = [None] * len(slow._feedback_fields)
    for j in range(8):
        for _ in range(20):
            args = (j, rng.uniform(model.q_min[j], model.q_max[j]), rng.uniform(-model.a_max[j], model.a_max[j]),
                    NodeStatus.FAULT, int(rng.integers(0, 16)))
            msg = codec.encode_feedback(*args)
            assert msg.data == slow.encode_feedback(*args).data
            assert codec.decode(msg) == slow.decode(msg) == codec.decode_feedback(j, msg.data)
            args = (j, rng.uniform(-model.a_max[j], model.a_max[j]), bool(rng.integers(0, 2)), int(rng.integers(0, 16)))
            cmd = codec.encode_command(*args)
            assert cmd.data == slow.encode_command(*args).data and codec.decode(cmd) == slow.decode(cmd)
    for make in (lambda c: c.encode_status(3, 5, 2, 17, 70000, 12), lambda c: c.encode_status(2, 0, 0, None, 0, 0),
                 lambda c: c.encode_errors(12.34, math.inf, 1), lambda c: c.encode_errors(-3.0, 1e9, 2),
                 lambda c: c.encode_operator(OperatorCommand.SEEK, 41, 3), lambda c: c.encode_clock(123456789, 1000, 4)):
        msg = make(codec)
        assert msg.data == make(slow).data
        assert dataclasses.astuple(codec.decode(msg)) == dataclasses.astuple(slow.decode(msg))


def test_a_value_the_dbc_table_lacks_is_named_not_fatal(codec):
    """A status frame with a right CRC can still carry a fault code the value table lacks (found by
    tests/test_fuzz.py): the panel, the session line and the operator CLI name it and go on."""
    from boomd.can import DaemonState, FaultCode, StatusFrame, value_name
    from sim_bridge.operator_panel import OperatorPanel

    assert value_name(FaultCode, 182) == "unknown 182"
    assert value_name(DaemonState, int(DaemonState.FAULT)) == "FAULT"
    import can

    with can.Bus(interface="virtual", channel="test-codec-unknown-value") as bus:
        panel = OperatorPanel(codec, bus, ["C01"])
        panel._seek(0.0)
        panel.take(StatusFrame(int(DaemonState.FAULT), 182, 0, 0, 0, 0))
        panel.poll(0.1)
    assert panel.phase == "fault" and panel.current.faults == ["unknown 182"]
