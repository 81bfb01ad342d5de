"""Encode and decode every boomd frame through cantools from `dbc/boom.dbc`.

The DBC is the only definition of the frames and of the protocol's enums (NodeStatus,
OperatorCommand, DaemonState, FaultCode: built from its value tables at import); this module
adds what a DBC can't say: the conversion between the DBC's units (deg, deg/s for revolute
joints) and the model's (rad, rad/s), and the AUTOSAR E2E protection (profile 2: CRC-8 0x2F in
byte 0, a 4-bit alive counter in the low nibble of byte 1, CRC over bytes 1..7 plus the
message's data ID), computed by the `autosar-e2e` package when it is installed, else by
cantools' `autosar.end_to_end` (both maintained implementations; a test shows they agree byte
for byte). Both the daemon and the sim bridge use this codec.

    codec = Codec()                                   # packaged DBC
    msg = codec.encode_feedback(joint=0, position=0.1, velocity=0.0, status=NodeStatus.OK, counter=3)
    frame = codec.decode(msg)                         # FeedbackFrame(joint=0, position=0.1…, …)

Joints are 0-based here (joint j is DBC message `JointFeedback{j+1}` / `RateCommand{j+1}`).
`decode` raises `E2EError` on a bad CRC or length and returns None for a foreign id; alive
counter sequencing is stateful and lives in `CounterMonitor`.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import can
import cantools
from cantools.autosar.end_to_end import compute_profile2_crc

try:  # the autosar-e2e package: the same profile 2, in C (about 6x faster per frame)
    from e2e.p02 import e2e_p02_check as _p02_check
    from e2e.p02 import e2e_p02_protect as _p02_protect
except ImportError:  # cantools' pure-Python implementation; tests show both agree
    _p02_check = _p02_protect = None

from boomd.errors import BoomdError

N_JOINTS = 8
FEEDBACK_FIELDS = ("Position", "Velocity", "Status", "Counter")  # what decode_feedback reads, in its order
HOLE_NONE = 4095  # HoleIndex value meaning "no hole selected"


def packaged_dbc_path() -> Path:
    """The DBC shipped with the package (in a checkout: a link to the repository's dbc/boom.dbc)."""
    return Path(str(resources.files("boomd") / "data" / "boom.dbc"))


def enum_name(label: str) -> str:
    """A DBC value label as a Python enum member name: CommLostStop → COMM_LOST_STOP, EStop → ESTOP,
    FEEDBACK_SILENT stays."""
    return re.sub(r"(?<=[a-z])(?=[A-Z])", "_", label).upper()


# The protocol's enums are the DBC's value tables (VAL_ lines), built here: enum → the message
# and signal whose table defines it (every message listed carries the same table).
ENUM_TABLES: dict[str, tuple[tuple[str, ...], str]] = {
    "NodeStatus": (tuple(f"JointFeedback{j + 1}" for j in range(N_JOINTS)), "Status"),
    "OperatorCommand": (("OperatorCommand",), "Command"),
    "DaemonState": (("BoomdStatus",), "State"),
    "FaultCode": (("BoomdStatus",), "FaultCode"),
}


def value_table(db, message: str, signal: str) -> dict[int, str]:
    """A signal's value table in `db` as {value: enum member name} (empty where it has none)."""
    choices = db.get_message_by_name(message).get_signal_by_name(signal).choices or {}
    return {int(value): enum_name(str(label)) for value, label in choices.items()}


def _dbc_enum(db, name: str) -> type[IntEnum]:
    messages, signal = ENUM_TABLES[name]
    table = value_table(db, messages[0], signal)
    return IntEnum(name, [(label, value) for value, label in sorted(table.items())], module=__name__)


# Their members are the DBC's labels (VAL_ lines of dbc/boom.dbc): NodeStatus.COMM_LOST_STOP is
# JointFeedback*.Status "CommLostStop", DaemonState.SEEKING is BoomdStatus.State "SEEKING".
_PACKAGED_DB = cantools.database.load_file(str(packaged_dbc_path()))
NodeStatus = _dbc_enum(_PACKAGED_DB, "NodeStatus")
OperatorCommand = _dbc_enum(_PACKAGED_DB, "OperatorCommand")
DaemonState = _dbc_enum(_PACKAGED_DB, "DaemonState")
FaultCode = _dbc_enum(_PACKAGED_DB, "FaultCode")
PROTOCOL_ENUMS = {e.__name__: e for e in (NodeStatus, OperatorCommand, DaemonState, FaultCode)}


def value_name(enum, value) -> str:
    """The DBC value table's name for a value read off the bus, or `unknown N`: a frame whose CRC
    is right can still carry a value the table does not have (another node's newer DBC, a fault),
    and whoever only reports it must not fall over on it."""
    member = enum._value2member_map_.get(int(value))
    return member.name if member is not None else f"unknown {int(value)}"


class E2EError(BoomdError):
    """A frame failed end-to-end protection (CRC or length); the daemon drops and counts it."""

    def __init__(self, frame_id: int, reason: str):
        self.frame_id = frame_id
        self.reason = reason
        super().__init__(f"frame 0x{frame_id:03X}: {reason}")


# --- decoded frames (model units: rad, rad/s, mm, mm/s) -----------------------------------

class FeedbackFrame(NamedTuple):
    """A joint's feedback. A NamedTuple (immutable like the other frames) because the daemon
    builds ~80 of them a cycle, and a frozen dataclass costs ~1 µs each to build, this ~0.3."""

    joint: int
    position: float
    velocity: float
    status: int
    counter: int
    position_raw: int  # encoder counts, for exact "did it change" checks


@dataclass(frozen=True)
class CommandFrame:
    joint: int
    rate: float
    enable: bool
    counter: int


@dataclass(frozen=True)
class StatusFrame:
    state: int
    fault_code: int
    fault_joint: int  # 0 = none, else 1-based joint number
    hole_index: int  # HOLE_NONE = none
    step_count: int
    counter: int


@dataclass(frozen=True)
class ErrorsFrame:
    collar_error_mm: float
    toe_error_mm: float
    counter: int


@dataclass(frozen=True)
class OperatorFrame:
    command: int
    hole_index: int
    counter: int


@dataclass(frozen=True)
class ClockFrame:
    """Simulated time from the sim bridge (`BusClock`, simulation only): `ticks` physics steps at
    `tick_rate_hz`. Whole steps, not seconds, so that a follower reads the very float the
    simulator computes (`t`), and lock step over the bus repeats lock step in one process bit
    for bit."""

    ticks: int
    tick_rate_hz: int
    counter: int

    @property
    def t(self) -> float:
        """Seconds: ticks × (1 / rate), the simulator's own formula (sim_bridge.plant.Plant.t)."""
        return self.ticks * (1.0 / self.tick_rate_hz)


def dbc_sha256(path: str | Path | None = None) -> str:
    return hashlib.sha256(Path(path or packaged_dbc_path()).read_bytes()).hexdigest()


class _Signal:
    """Quantisation of one scaled signal, with the unit factor to model units."""

    def __init__(self, message, name: str):
        sig = message.get_signal_by_name(name)
        self.name = name
        self.scale = float(sig.scale)
        self.unit = sig.unit or ""
        self.to_model = math.pi / 180.0 if self.unit.startswith("deg") else 1.0
        bits = sig.length
        self.raw_min = -(1 << (bits - 1)) if sig.is_signed else 0
        self.raw_max = (1 << (bits - 1)) - 1 if sig.is_signed else (1 << bits) - 1

    def raw(self, value_model: float, toward_zero: bool = False) -> int:
        """Model units → raw counts, clamped to the signal's range. `toward_zero` truncates
        so a command is never larger in magnitude than what the limit layer allowed."""
        x = value_model / self.to_model / self.scale
        r = int(x) if toward_zero else int(round(x))
        return min(max(r, self.raw_min), self.raw_max)

    def value(self, raw: int) -> float:
        return raw * self.scale * self.to_model


class _Layout:
    """A message's signals as shifts and masks of its payload read as one little-endian integer:
    raw values in and out, no scaling, what cantools' `encode`/`decode(scaling=False)` give (a test
    checks that they agree on every message of the DBC) for ~1 µs a frame instead of ~5-10 µs;
    the daemon handles ~90 frames a cycle. Read from cantools' message, so the DBC stays the one
    definition; a message with a signal this cannot express (big-endian, float, multiplexed)
    has no layout and goes through cantools."""

    def __init__(self, message):
        if message.is_multiplexed():
            raise ValueError(f"{message.name} is multiplexed")
        self.length = message.length
        self.fields: dict[str, tuple[int, int, int]] = {}  # name → (shift, mask, sign bit or 0)
        for sig in message.signals:
            if sig.byte_order != "little_endian" or sig.is_float:
                raise ValueError(f"{message.name}.{sig.name} is not a little-endian integer")
            self.fields[sig.name] = (sig.start, (1 << sig.length) - 1, 1 << (sig.length - 1) if sig.is_signed else 0)

    @classmethod
    def of(cls, message) -> "_Layout | None":
        try:
            return cls(message)
        except ValueError:
            return None

    def get(self, x: int, name: str) -> int:
        """Signal `name`'s raw value from the payload as an integer `x`."""
        shift, mask, sign = self.fields[name]
        v = (x >> shift) & mask
        return v - (sign << 1) if v & sign else v

    def decode(self, data) -> dict[str, int]:
        x = int.from_bytes(data, "little")
        return {name: self.get(x, name) for name in self.fields}

    def encode(self, raw: dict[str, int]) -> bytes:
        """The payload of raw values (two's complement where signed; a signal left out is zero)."""
        x = 0
        fields = self.fields
        for name, value in raw.items():
            shift, mask, _ = fields[name]
            x |= (int(value) & mask) << shift
        return x.to_bytes(self.length, "little")


class Frame(can.Message):
    """A can.Message that copies itself cheaply. python-can's virtual bus deep-copies every frame
    for every receiver, and copy.deepcopy of the bytearray payload goes the slow, generic
    reduce path (~3 µs; a 20× HIL session sends ~18 000 frames a second)."""

    __slots__ = ()

    def __deepcopy__(self, memo):
        return Frame(timestamp=self.timestamp, arbitration_id=self.arbitration_id, is_extended_id=self.is_extended_id,
                     is_remote_frame=self.is_remote_frame, is_error_frame=self.is_error_frame, channel=self.channel,
                     dlc=self.dlc, data=bytearray(self.data), is_fd=self.is_fd, is_rx=self.is_rx,
                     bitrate_switch=self.bitrate_switch, error_state_indicator=self.error_state_indicator)


class Codec:
    """All frames of dbc/boom.dbc. Thread-compatible (no mutable state)."""

    def __init__(self, dbc_path: str | Path | None = None, model=None):
        self.dbc_path = Path(dbc_path) if dbc_path else packaged_dbc_path()
        try:
            self.db = cantools.database.load_file(str(self.dbc_path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise BoomdError(f"{self.dbc_path}: cannot load DBC: {exc}") from None
        self.dbc_sha256 = dbc_sha256(self.dbc_path)
        get = self.db.get_message_by_name
        try:
            self.feedback_msgs = [get(f"JointFeedback{j + 1}") for j in range(N_JOINTS)]
            self.command_msgs = [get(f"RateCommand{j + 1}") for j in range(N_JOINTS)]
            self.status_msg = get("BoomdStatus")
            self.errors_msg = get("BoomdErrors")
            self.operator_msg = get("OperatorCommand")
            self.clock_msg = get("BusClock")
        except KeyError as exc:
            raise BoomdError(f"{self.dbc_path}: missing message {exc}") from None
        self._data_id = {m.frame_id: self._e2e_data_id(m) for m in self.db.messages}
        # Profile 2 picks the data ID from a 16-entry list by counter; ours repeats one ID.
        self._data_id_list = {fid: bytes([did]) * 16 for fid, did in self._data_id.items()}
        self.e2e_backend = "autosar-e2e" if _p02_check is not None else "cantools"
        self._check_layout()
        self._check_value_tables()
        self._pos = [_Signal(m, "Position") for m in self.feedback_msgs]
        self._vel = [_Signal(m, "Velocity") for m in self.feedback_msgs]
        self._rate = [_Signal(m, "RateSetpoint") for m in self.command_msgs]
        self._errors = _Signal(self.errors_msg, "CollarError")
        # HoleIndex's top value means "no hole"; the values below it address the plan's holes.
        self.addressable_holes = min(_Signal(m, "HoleIndex").raw_max for m in (self.status_msg, self.operator_msg))
        self.feedback_ids = [m.frame_id for m in self.feedback_msgs]
        self.command_ids = [m.frame_id for m in self.command_msgs]
        self.STATUS_ID = self.status_msg.frame_id
        self.ERRORS_ID = self.errors_msg.frame_id
        self.OPERATOR_ID = self.operator_msg.frame_id
        self.CLOCK_ID = self.clock_msg.frame_id
        self.clock_tick_rate_max = _Signal(self.clock_msg, "TickRate").raw_max
        self.clock_ticks_max = _Signal(self.clock_msg, "Ticks").raw_max
        self._layouts = {m.frame_id: _Layout.of(m) for m in self.db.messages}
        # (shift, mask, sign bit) of Position, Velocity, Status, Counter per joint, and the scale and
        # unit factors of position and velocity, looked up once: decode_feedback runs ~800 times a
        # second. None: through cantools.
        self._feedback_fields = [None if layout is None else tuple(layout.fields[n] for n in FEEDBACK_FIELDS)
                                 for layout in (self._layouts[fid] for fid in self.feedback_ids)]
        self._feedback_scales = [(pos.scale, pos.to_model, vel.scale, vel.to_model) for pos, vel in zip(self._pos, self._vel)]
        self._kind = {}
        for j, fid in enumerate(self.feedback_ids):
            self._kind[fid] = ("feedback", j)
        for j, fid in enumerate(self.command_ids):
            self._kind[fid] = ("command", j)
        self._kind[self.STATUS_ID] = ("status", None)
        self._kind[self.ERRORS_ID] = ("errors", None)
        self._kind[self.OPERATOR_ID] = ("operator", None)
        self._kind[self.CLOCK_ID] = ("clock", None)
        if model is not None:
            self.check_model(model)

    # --- setup ------------------------------------------------------------------------

    def _e2e_data_id(self, message) -> int:
        attr = (message.dbc.attributes if message.dbc else {}).get("E2EDataID")
        if attr is None:
            raise BoomdError(f"{self.dbc_path}: message {message.name} has no E2EDataID attribute")
        return int(attr.value)

    def _check_layout(self) -> None:
        """Every message must carry the E2E profile-2 layout this codec and `check_e2e` rely on."""
        for m in self.db.messages:
            for name, start, length in (("CRC", 0, 8), ("Counter", 8, 4)):
                try:
                    sig = m.get_signal_by_name(name)
                except KeyError:
                    raise BoomdError(f"{self.dbc_path}: message {m.name} has no {name} signal") from None
                if (sig.start, sig.length, sig.byte_order) != (start, length, "little_endian") or m.length != 8:
                    raise BoomdError(f"{self.dbc_path}: {m.name}.{name} must be {start}|{length} little-endian in 8 bytes")

    def _check_value_tables(self) -> None:
        """A DBC other than the packaged one must carry the value tables the enums were built from."""
        for name, (messages, signal) in ENUM_TABLES.items():
            expected = {int(m): m.name for m in PROTOCOL_ENUMS[name]}
            for message in messages:
                try:
                    table = value_table(self.db, message, signal)
                except KeyError:
                    raise BoomdError(f"{self.dbc_path}: message {message} has no {signal} signal") from None
                if table != expected:
                    raise BoomdError(f"{self.dbc_path}: {message}.{signal} value table {table} differs from "
                                     f"{name} {expected} (the packaged DBC's)")

    def check_model(self, model) -> None:
        """Refuse a boom model whose joint types disagree with the DBC's units."""
        for j in range(N_JOINTS):
            linear = self._pos[j].unit == "mm"
            if bool(model.prismatic[j]) != linear:
                raise BoomdError(f"{self.dbc_path}: {self.feedback_msgs[j].name} position unit "
                                 f"{self._pos[j].unit!r} does not fit joint {j + 1} ({model.joint_names[j]}) of {model.source}")

    def resolution(self, joint: int) -> float:
        """One encoder count of `joint` in model units (rad or mm)."""
        return self._pos[joint].value(1)

    def rate_resolution(self, joint: int) -> float:
        return self._rate[joint].value(1)

    def rate_limit(self, joint: int) -> float:
        """The largest rate magnitude RateSetpoint carries both ways, in model units per second."""
        sig = self._rate[joint]
        return min(-sig.value(sig.raw_min), sig.value(sig.raw_max))

    @property
    def ids(self) -> set[int]:
        return set(self._kind)

    def can_filters(self) -> list[dict]:
        """python-can filters for every id of the DBC (foreign ids never reach the daemon)."""
        # Where a bus filters in software (python-can's virtual bus tries them in order), the
        # feedback ids, 80 of every 90 frames the daemon reads, are tried first.
        order = sorted(self._kind, key=lambda fid: (self._kind[fid][0] != "feedback", fid))
        return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in order]

    # --- E2E ---------------------------------------------------------------------------

    def _protect(self, message, data: bytes) -> can.Message:
        buf = bytearray(data)
        if _p02_protect is not None:
            _p02_protect(buf, self._data_id_list[message.frame_id], length=8, increment_counter=False)
        else:
            buf[0] = compute_profile2_crc(bytes(buf), self._data_id[message.frame_id])
        return Frame(arbitration_id=message.frame_id, data=buf, is_extended_id=False)

    def check_e2e(self, frame_id: int, data: bytes) -> int:
        """Verify length and CRC; return the alive counter (profile 2: low nibble of byte 1,
        the DBC's Counter signal 8|4, checked at load). Cheap enough for every frame, so the
        daemon checks all of them and decodes only the newest of each joint."""
        if len(data) != 8:
            raise E2EError(frame_id, f"length {len(data)}, expected 8")
        if _p02_check is not None:
            ok = _p02_check(data, self._data_id_list[frame_id], length=8)
        else:
            ok = compute_profile2_crc(bytes(data), self._data_id[frame_id]) == data[0]
        if not ok:
            raise E2EError(frame_id, "bad CRC")
        return data[1] & 0x0F

    # --- encoding (model units in) -------------------------------------------------------

    def _encode(self, message, raw: dict[str, int]) -> bytes:
        """Raw values already within their signals' ranges (the callers clamp or mask them), so
        cantools' strict check is not needed; its layout's encoding where the message has one."""
        layout = self._layouts[message.frame_id]
        if layout is not None:
            return layout.encode(raw)
        return message.encode(raw, scaling=False, strict=False)

    def encode_feedback(self, joint: int, position: float, velocity: float, status: int, counter: int,
                        position_raw: int | None = None) -> can.Message:
        m = self.feedback_msgs[joint]
        p = self._pos[joint]
        praw = p.raw(position) if position_raw is None else position_raw
        v = self._vel[joint]
        # Raw values are clamped to the signal ranges already, so cantools' strict check is skipped.
        data = self._encode(m, {"CRC": 0, "Counter": counter & 0xF, "Status": int(status) & 0xF,
                                "Position": min(max(int(praw), p.raw_min), p.raw_max), "Velocity": v.raw(velocity)})
        return self._protect(m, data)

    def encode_command(self, joint: int, rate: float, enable: bool, counter: int) -> can.Message:
        """Rate in model units; quantised toward zero so the sent rate never exceeds the request."""
        m = self.command_msgs[joint]
        raw = self._rate[joint].raw(rate, toward_zero=True) if enable else 0
        data = self._encode(m, {"CRC": 0, "Counter": counter & 0xF, "Enable": int(bool(enable)), "RateSetpoint": raw})
        return self._protect(m, data)

    def encode_status(self, state: int, fault_code: int, fault_joint: int, hole_index: int | None,
                      step_count: int, counter: int) -> can.Message:
        hole = HOLE_NONE if hole_index is None or hole_index < 0 else min(int(hole_index), HOLE_NONE)
        data = self._encode(self.status_msg, {"CRC": 0, "Counter": counter & 0xF, "State": int(state) & 0xF,
                                              "FaultCode": int(fault_code) & 0xFF, "FaultJoint": int(fault_joint) & 0xF,
                                              "HoleIndex": hole, "StepCount": int(step_count) & 0xFFFF})
        return self._protect(self.status_msg, data)

    def encode_errors(self, collar_error_mm: float, toe_error_mm: float, counter: int) -> can.Message:
        def raw(x):
            return self._errors.raw(x) if math.isfinite(x) else self._errors.raw_max
        data = self._encode(self.errors_msg, {"CRC": 0, "Counter": counter & 0xF, "CollarError": raw(collar_error_mm),
                                              "ToeError": raw(toe_error_mm)})
        return self._protect(self.errors_msg, data)

    def encode_operator(self, command: int, hole_index: int | None, counter: int) -> can.Message:
        hole = HOLE_NONE if hole_index is None else int(hole_index)
        if not 0 <= hole <= HOLE_NONE:
            raise BoomdError(f"hole index {hole_index} does not fit the OperatorCommand frame (0…{HOLE_NONE - 1})")
        data = self.operator_msg.encode({"CRC": 0, "Counter": counter & 0xF, "Command": int(command),
                                         "HoleIndex": hole}, scaling=False)
        return self._protect(self.operator_msg, data)

    def encode_clock(self, ticks: int, tick_rate_hz: int, counter: int) -> can.Message:
        """The simulated time as `ticks` steps of a `tick_rate_hz` clock (BusClock, simulation only)."""
        if not (isinstance(tick_rate_hz, int) and 1 <= tick_rate_hz <= self.clock_tick_rate_max):
            raise BoomdError(f"BusClock: tick rate {tick_rate_hz!r} Hz is not a whole number in 1…{self.clock_tick_rate_max}")
        if not 0 <= ticks <= self.clock_ticks_max:
            raise BoomdError(f"BusClock: {ticks} ticks do not fit the frame (0…{self.clock_ticks_max})")
        data = self.clock_msg.encode({"CRC": 0, "Counter": counter & 0xF, "TickRate": tick_rate_hz, "Ticks": int(ticks)},
                                     scaling=False)
        return self._protect(self.clock_msg, data)

    # --- decoding (model units out) ------------------------------------------------------

    def kind(self, frame_id: int):
        """('feedback'|'command'|'status'|'errors'|'operator'|'clock', joint or None), or None if foreign."""
        return self._kind.get(frame_id)

    def decode_feedback(self, joint: int, data) -> FeedbackFrame:
        """Joint `joint`'s feedback payload (8 bytes, E2E already checked: the daemon checks every
        frame with `check_e2e` first and decodes each valid one, ~80 a cycle)."""
        fields = self._feedback_fields[joint]
        if fields is None:
            s = self.feedback_msgs[joint].decode(bytes(data), decode_choices=False, scaling=False)
            praw, vraw, status, counter = (int(s["Position"]), int(s["Velocity"]), int(s["Status"]), int(s["Counter"]))
        else:
            x = int.from_bytes(data, "little")
            (ps, pm, pn), (vs, vm, vn), (ss, sm, _), (cs, cm, _) = fields
            praw, vraw = (x >> ps) & pm, (x >> vs) & vm
            if praw & pn:
                praw -= pn << 1
            if vraw & vn:
                vraw -= vn << 1
            status, counter = (x >> ss) & sm, (x >> cs) & cm
        p_scale, p_unit, v_scale, v_unit = self._feedback_scales[joint]  # as _Signal.value: raw · scale · unit
        return FeedbackFrame(joint, praw * p_scale * p_unit, vraw * v_scale * v_unit, status, counter, praw)

    def decode(self, msg: can.Message, check: bool = True):
        """Decode a frame of the DBC; None for a foreign id; E2EError when protection fails."""
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        kind = self._kind.get(msg.arbitration_id)
        if kind is None:
            return None
        data = bytes(msg.data)
        if check:
            self.check_e2e(msg.arbitration_id, data)
        elif len(data) != 8:
            raise E2EError(msg.arbitration_id, f"length {len(data)}, expected 8")
        name, joint = kind
        if name == "feedback":
            return self.decode_feedback(joint, data)
        layout = self._layouts[msg.arbitration_id]
        if layout is not None:
            s = layout.decode(data)
        else:
            s = self.db.get_message_by_frame_id(msg.arbitration_id).decode(data, decode_choices=False, scaling=False)
        if name == "command":
            return CommandFrame(joint, self._rate[joint].value(int(s["RateSetpoint"])), bool(s["Enable"]), int(s["Counter"]))
        if name == "status":
            return StatusFrame(int(s["State"]), int(s["FaultCode"]), int(s["FaultJoint"]), int(s["HoleIndex"]),
                               int(s["StepCount"]), int(s["Counter"]))
        if name == "errors":
            return ErrorsFrame(self._errors.value(int(s["CollarError"])), self._errors.value(int(s["ToeError"])),
                               int(s["Counter"]))
        if name == "clock":
            return ClockFrame(int(s["Ticks"]), int(s["TickRate"]), int(s["Counter"]))
        return OperatorFrame(int(s["Command"]), int(s["HoleIndex"]), int(s["Counter"]))


class AliveCounter:
    """The sender's 4-bit alive counter: 0, 1, …, 15, 0, …"""

    def __init__(self, start: int = 0):
        self.value = (start - 1) & 0xF

    def next(self) -> int:
        self.value = (self.value + 1) & 0xF
        return self.value


class CounterCheck(IntEnum):
    OK = 0
    INITIAL = 1
    REPEATED = 2
    WRONG_SEQUENCE = 3


# The members looked up once: an enum member's lookup on its class costs ~0.15 µs, and the
# counter of every feedback frame is checked (~800 a second).
_OK, _INITIAL, _REPEATED, _WRONG_SEQUENCE = (CounterCheck.OK, CounterCheck.INITIAL, CounterCheck.REPEATED,
                                             CounterCheck.WRONG_SEQUENCE)


class CounterMonitor:
    """The receiver's alive-counter check (E2E profile 2 style): each new counter must advance
    by 1…max_delta (mod 16). A repeat means a frozen sender; a larger jump, lost frames."""

    def __init__(self, max_delta: int = 3):
        self.max_delta = max_delta
        self.last: int | None = None

    def check(self, counter: int) -> CounterCheck:
        if self.last is None:
            self.last = counter
            return _INITIAL
        delta = (counter - self.last) & 0xF
        if delta == 0:
            return _REPEATED
        self.last = counter
        return _OK if delta <= self.max_delta else _WRONG_SEQUENCE

    def reset(self) -> None:
        self.last = None
