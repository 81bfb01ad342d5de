"""The daemon's MCAP log (SPEC §8): JSON-encoded channels, Foxglove well-known schemas where
there is one, crash-safe by small chunks flushed on a timer, rotated by size or duration.

The python `mcap` Writer keeps a chunk in memory until it is full; `McapLog.maybe_flush`
finishes the chunk every `flush_interval_s` (at the last cycle before the interval would be
exceeded, not the first after), so a SIGKILL loses at most that much, and once it holds
`chunk_size` bytes: between cycles, where the daemon calls it, not inside the write that fills
it (writing a 64 kB chunk out took a few tenths of a millisecond of every ~18th cycle). Repeated events are
bounded by `EventThrottle` (a flood of bad frames is a count, not ten thousand events). A killed
file has no summary section: `read_log` reads any file front to back (the mcap library's
`NonSeekingReader(...).iter_messages(log_time_order=False)`, docs/logs.md) and stops at the
last whole record, so a truncated log still reads back.

Every message is strict JSON (RFC 8259, UTF-8): a non-finite number (the posture before the
first feedback, a NaN request) is written as null, so any JSON parser reads every message.

Channels
    /boomd/cycle        boomd.Cycle: one record per control cycle
    /can/rx, /can/tx    boomd.CanFrames: every raw frame received / sent in the cycle
    /boomd/joint_states boomd.JointStates: name, position, velocity (rad, mm)
    /tf                 foxglove.FrameTransforms: the DH frames, for Foxglove's 3-D panel (m)
    /boomd/log          foxglove.Log: events (state changes, faults, operator commands)
    /boomd/scene        foxglove.SceneUpdate: the boom as a line through its joints, the target hole
  and in a HIL demo's log only (`add_topics(SIM_TOPICS)`, written by sim_bridge.session):
    /sim/true_q         boomd.SimTruth: the simulated boom's true posture at each daemon command
    /sim/visit          boomd.SimVisit: each hole the operator panel sought, when it ended
"""

from __future__ import annotations

import json
import math
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import orjson
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.records import Chunk, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

# foxglove.Log levels
DEBUG, INFO, WARNING, ERROR, FATAL = 1, 2, 3, 4, 5

_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_NUMS = {"type": "array", "items": {"type": "number"}}
# Arrays that hold NaN in memory before valid data exists (q before the first feedback): null in JSON.
_NUMS_OR_NULL = {"type": "array", "items": {"type": ["number", "null"]},
                 "description": "null where the value is not known (no valid feedback yet) or not finite"}

SCHEMAS: dict[str, dict] = {
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms", "type": "object",
        "properties": {"transforms": {"type": "array", "items": {
            "title": "foxglove.FrameTransform", "type": "object",
            "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                           "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT}}}},
    },
    "foxglove.Log": {
        "title": "foxglove.Log", "type": "object",
        "properties": {"timestamp": _TIME, "level": {"type": "integer", "description": "1 debug … 5 fatal"},
                       "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
                       "line": {"type": "integer"}},
    },
    "boomd.JointStates": {
        "title": "boomd.JointStates", "type": "object",
        "properties": {"timestamp": _TIME, "name": {"type": "array", "items": {"type": "string"}},
                       "position": _NUMS, "velocity": _NUMS, "unit": {"type": "array", "items": {"type": "string"}}},
    },
    "boomd.CanFrames": {
        "title": "boomd.CanFrames", "type": "object",
        "description": "the frames of one cycle, column by column: frame i is t_us[i], id[i], dlc[i], data[i]",
        "properties": {"cycle": {"type": "integer"},
                       "t_us": {"type": "array", "items": {"type": "integer"},
                                "description": "daemon time of arrival (rx) or of the cycle (tx), microseconds"},
                       "id": {"type": "array", "items": {"type": "integer"}},
                       "dlc": {"type": "array", "items": {"type": "integer"}},
                       "data": {"type": "array", "items": {"type": "string"}, "description": "payload, hex"}},
    },
    "boomd.Cycle": {
        "title": "boomd.Cycle", "type": "object",
        "properties": {
            "t": {"type": "number", "description": "daemon monotonic time, s"},
            "cycle": {"type": "integer"}, "jitter_ms": {"type": "number"}, "compute_ms": {"type": "number", "description": "the previous cycle's, wall"},
            "cpu_ms": {"type": "number", "description": "the previous cycle's, thread CPU time"},
            "send_ms": {"type": "number", "description": "the previous cycle's start → last frame sent"}, "overruns": {"type": "integer"}, "state": {"type": "string"}, "fault": {"type": "string"},
            "fault_joint": {"type": "integer"}, "hole_index": {"type": ["integer", "null"]},
            "hole_id": {"type": ["string", "null"]}, "q": _NUMS_OR_NULL, "qd": _NUMS_OR_NULL, "target_collar_mm": _NUMS,
            "target_toe_mm": _NUMS, "delta_current_mm": _NUMS, "delta_preview_mm": _NUMS,
            "controller_output": {"type": "array", "items": {"type": ["number", "string", "null"]},
                                  "description": "the request; a non-finite one as its text (\"nan\", \"inf\")"},
            "limited_output": _NUMS, "enable": {"type": "boolean"},
            "limits_acted": {"type": "array", "items": {"type": "array", "items": {"type": "string"}}},
            "faults": {"type": "array", "items": {"type": "string"}},
            "drops": {"type": "object"}, "step_count": {"type": "integer"},
        },
    },
}

_POINT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_LINE = {"type": "object", "title": "foxglove.LinePrimitive", "properties": {
    "type": {"type": "integer", "description": "0 line strip, 1 line loop, 2 line list"}, "pose": _POSE,
    "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
    "points": {"type": "array", "items": _POINT}, "color": _COLOR, "colors": {"type": "array", "items": _COLOR},
    "indices": {"type": "array", "items": {"type": "integer"}}}}
_ANY_ARRAY = {"type": "array", "items": {"type": "object"}}
SCHEMAS["foxglove.SceneUpdate"] = {
    "title": "foxglove.SceneUpdate", "type": "object",
    "properties": {
        "deletions": _ANY_ARRAY,
        "entities": {"type": "array", "items": {"title": "foxglove.SceneEntity", "type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
            "frame_locked": {"type": "boolean"}, "metadata": _ANY_ARRAY, "arrows": _ANY_ARRAY, "cubes": _ANY_ARRAY,
            "spheres": _ANY_ARRAY, "cylinders": _ANY_ARRAY, "lines": {"type": "array", "items": _LINE},
            "triangles": _ANY_ARRAY, "texts": _ANY_ARRAY, "models": _ANY_ARRAY}}},
    },
}

_OPT_NUM = {"type": ["number", "null"]}
SCHEMAS["boomd.SimTruth"] = {
    "title": "boomd.SimTruth", "type": "object",
    "description": "the simulated boom when joint 1's command of a daemon cycle arrived (the truth the "
                   "demo's per-hole errors are computed from)",
    "properties": {"t": {"type": "number", "description": "simulated time since the run started, s"},
                   "q": _NUMS, "rates": {**_NUMS, "description": "the set-points the nodes accepted"}},
}
SCHEMAS["boomd.SimVisit"] = {
    "title": "boomd.SimVisit", "type": "object",
    "description": "one hole the operator panel sought (simulated seconds since the run started)",
    "properties": {"index": {"type": "integer"}, "id": {"type": "string"}, "seek_s": {"type": "number"},
                   "start_s": _OPT_NUM, "end_s": _OPT_NUM, "aligned": {"type": "boolean"},
                   "steps": {"type": ["integer", "null"]}, "daemon_collar_mm": _OPT_NUM, "daemon_toe_mm": _OPT_NUM,
                   "faults": {"type": "array", "items": {"type": "string"}}, "resets": {"type": "integer"}},
}

SIM_TOPICS = {"/sim/true_q": "boomd.SimTruth", "/sim/visit": "boomd.SimVisit"}

TOPICS = {
    "/boomd/cycle": "boomd.Cycle",
    "/can/rx": "boomd.CanFrames",
    "/can/tx": "boomd.CanFrames",
    "/boomd/joint_states": "boomd.JointStates",
    "/tf": "foxglove.FrameTransforms",
    "/boomd/log": "foxglove.Log",
    "/boomd/scene": "foxglove.SceneUpdate",
}


# json.dumps with these options builds a new encoder per call: ~7 messages a cycle share one.
_STRICT_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def encode_json(obj) -> bytes:
    """Strict JSON (UTF-8): non-finite floats become null. orjson writes it (~30x faster than the
    standard encoder: a cycle's messages took ~0.12 ms, a tenth of the cycle), null for NaN and
    ±inf by itself; what orjson does not take (a numpy scalar, a key that is not a string) goes
    through the standard encoder, which rebuilds only a message that holds NaN or ±inf."""
    try:
        return orjson.dumps(obj)
    except TypeError:
        pass
    try:
        return _STRICT_JSON.encode(obj).encode()
    except ValueError:
        return _STRICT_JSON.encode(_finite_or_none(obj)).encode()


def _finite_or_none(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    return obj


def stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def log_message(ns: int, level: int, message: str, name: str = "boomd") -> dict:
    """foxglove.Log: one event (the log's /boomd/log, and the live view's)."""
    return {"timestamp": stamp(ns), "level": level, "message": message, "name": name, "file": "", "line": 0}


def frame_transforms(model, q, ns: int) -> dict:
    """foxglove.FrameTransforms for the DH chain: tunnel → boom_base → joint_1 … joint_7 →
    drill_end (m). Each link is Rz(θ)·Tz(d)·Tx(a)·Rx(α): translation (a cos θ, a sin θ, d), rotation
    the quaternion product q_z(θ) ⊗ q_x(α), in closed form (cheaper than from the matrices)."""
    from boomd.kinematics import dh_parameters

    theta, d = dh_parameters(model, np.asarray(q, dtype=float))
    a = model.a_mm
    ch, sh = np.cos(theta / 2), np.sin(theta / 2)
    ca, sa = np.cos(model.alpha / 2), np.sin(model.alpha / 2)
    rows = np.stack([a * np.cos(theta) / 1000.0, a * np.sin(theta) / 1000.0, d / 1000.0,
                     ch * sa, sh * sa, sh * ca, ch * ca], 1).tolist()
    ts = stamp(ns)
    out = [{"timestamp": ts, "parent_frame_id": "tunnel", "child_frame_id": "boom_base",
            "translation": {"x": 0.0, "y": 0.0, "z": model.pivot_height_mm / 1000.0},
            "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}]
    parent = "boom_base"
    n = len(rows)
    for i, (tx, ty, tz, qx, qy, qz, qw) in enumerate(rows):
        child = f"joint_{i + 1}" if i + 1 < n else "drill_end"
        out.append({"timestamp": ts, "parent_frame_id": parent, "child_frame_id": child,
                    "translation": {"x": tx, "y": ty, "z": tz}, "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}})
        parent = child
    return {"transforms": out}


def _entity(ns: int, eid: str, points_m, color, thickness: float) -> dict:
    return {"timestamp": stamp(ns), "frame_id": "boom_base", "id": eid, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
            "lines": [{"type": 0, "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                                           "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                       "thickness": thickness, "scale_invariant": False,
                       "points": [{"x": float(p[0]), "y": float(p[1]), "z": float(p[2])} for p in points_m],
                       "color": dict(zip("rgba", color)), "colors": [], "indices": []}],
            "triangles": [], "texts": [], "models": []}


def scene_update(frames_mm: np.ndarray, ns: int, collar_mm=None, toe_mm=None) -> dict:
    """foxglove.SceneUpdate: the boom (base, joint origins, bit) and the target hole (m)."""
    entities = [_entity(ns, "boom", frames_mm[:, :3, 3] / 1000.0, (1.0, 0.75, 0.1, 1.0), 0.08)]
    if collar_mm is not None:
        entities.append(_entity(ns, "target_hole", np.stack([collar_mm, toe_mm]) / 1000.0, (0.2, 0.8, 1.0, 1.0), 0.04))
    return {"deletions": [], "entities": entities}


EVENT_BURST = 10  # events of one kind logged per window; the rest are counted
EVENT_WINDOW_S = 1.0  # daemon seconds
EVENT_TOTAL_BURST = 50  # events of all kinds per window (kinds that vary are a flood too); errors excepted


class EventThrottle:
    """Bounded events: at most EVENT_BURST of one kind (its key, by default its text) and
    EVENT_TOTAL_BURST of all kinds per EVENT_WINDOW_S of daemon time; what is held back is
    counted and told in one event when its window closes, e.g. "… 9,990 more in 1 s: operator
    frame dropped: bad CRC". Errors (level 4 and up: FAULT, ESTOP) pass the total limit, never
    their own kind's."""

    def __init__(self, burst: int = EVENT_BURST, total_burst: int = EVENT_TOTAL_BURST,
                 window_s: float = EVENT_WINDOW_S):
        self.burst, self.total_burst, self.window_s = burst, total_burst, window_s
        self._kinds: dict[str, list] = {}  # key → [window start, passed, held back, level, last text]
        self._total: list = [-math.inf, 0, 0, 0, ""]  # the same for all kinds together
        self.held_back = 0  # events held back in all (told as counts)

    def admit(self, t: float, level: int, text: str, key: str | None = None) -> list[tuple[int, str]]:
        """The events to log now for this one at daemon time t: it, the counts of windows that
        closed, or nothing (held back)."""
        out = self.due(t)
        kind = self._kinds.get(key or text)
        total = self._total
        if t >= total[0] + self.window_s:
            total[:] = [t, 0, 0, level, text]
        held = kind if kind is not None and kind[1] >= self.burst else None
        if held is None and total[1] >= self.total_burst and level < 4:
            held = total  # no entry for its kind: a flood of texts that all differ stays one count
        if held is not None:
            held[2] += 1
            held[3], held[4] = max(held[3], level), text
            self.held_back += 1
            return out
        if kind is None:
            kind = self._kinds[key or text] = [t, 0, 0, level, text]
        kind[1] += 1
        total[1] += 1
        out.append((level, text))
        return out

    def due(self, t: float) -> list[tuple[int, str]]:
        """The counts of the windows that have closed by daemon time t (call once a cycle)."""
        out = []
        for key in [k for k, w in self._kinds.items() if t >= w[0] + self.window_s]:
            start, _, held, level, text = self._kinds.pop(key)
            if held:
                out.append((level, f"… {held:,} more in {self.window_s:g} s: {text}"))
        total = self._total
        if total[2] and t >= total[0] + self.window_s:
            out.append((total[3], f"… {total[2]:,} more events in {self.window_s:g} s (the last: {total[4]})"))
            total[2] = 0
        return out


CHUNK_CAP = 4  # × chunk_size: where the mcap writer finishes a chunk by itself
MESSAGE_RECORD_BYTES = 31  # an MCAP Message record's bytes besides its data (opcode, length, fields)


class McapLog:
    """One run's log, rotated into files `<prefix>-<start>-<n>.mcap` under `directory`."""

    def __init__(self, directory: str | Path, metadata: dict[str, dict[str, str]], *, rotate_bytes: float = 256e6,
                 rotate_s: float = 3600.0, chunk_size: int = 65536, flush_interval_s: float = 0.5,
                 prefix: str = "boomd", keep_bytes: float = 0.0, keep_s: float = 0.0):
        self.directory = Path(directory)
        self.keep_bytes, self.keep_s, self._run_prefix = keep_bytes, keep_s, prefix  # retention (prune_logs)
        self.pruned: list[Path] = []
        self.directory.mkdir(parents=True, exist_ok=True)
        self.metadata = metadata
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.chunk_size = int(chunk_size)
        self.flush_interval_s = flush_interval_s
        self.prefix = f"{prefix}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{os.getpid()}"
        self.files: list[Path] = []
        self.topics = dict(TOPICS)  # topic → schema name; add_topics adds more, kept across rotation
        self.messages = 0
        self._stream = None
        self._writer: Writer | None = None
        self._open()
        self._prune()

    def _prune(self) -> None:
        """Retention at open and at each rotation, so the disk never fills: see prune_logs."""
        self.pruned += prune_logs(self.directory, self.keep_bytes, self.keep_s, prefix=self._run_prefix,
                                  spare=(self.path,))

    def _open(self) -> None:
        path = self.directory / f"{self.prefix}-{len(self.files):03d}.mcap"
        self.files.append(path)
        self._stream = open(path, "wb")
        # The writer finishes a chunk itself only past CHUNK_CAP times chunk_size (a caller that never
        # calls maybe_flush); maybe_flush finishes it at chunk_size.
        w = Writer(self._stream, chunk_size=CHUNK_CAP * self.chunk_size, compression=CompressionType.NONE)
        w.start(profile="", library="boomd")
        for name, data in self.metadata.items():
            w.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._channels = {}
        self._schema_ids = {name: w.register_schema(name, "jsonschema", json.dumps(s).encode())
                            for name, s in SCHEMAS.items()}
        self._writer = w
        self._register(self.topics)
        self._opened_at = time.monotonic()
        self._last_flush = time.monotonic()
        self._chunk_bytes = 0  # message records in the open chunk
        self._seq = 0
        self._stream.flush()

    def _register(self, topics: dict[str, str]) -> None:
        for topic, schema in topics.items():
            self._channels[topic] = self._writer.register_channel(topic, "json", self._schema_ids[schema])

    def add_topics(self, topics: dict[str, str]) -> None:
        """More channels (topic → a schema of SCHEMAS), in this file and every rotated one."""
        new = {t: s for t, s in topics.items() if t not in self.topics}
        self.topics.update(new)
        self._register(new)

    @property
    def path(self) -> Path:
        return self.files[-1]

    def write(self, topic: str, log_time_ns: int, obj: dict) -> bytes:
        """Log `obj` as strict JSON; returns the encoded message (the live view sends the same bytes)."""
        data = encode_json(obj)
        self._seq += 1
        self._writer.add_message(self._channels[topic], log_time=log_time_ns, publish_time=log_time_ns,
                                 data=data, sequence=self._seq)
        self._chunk_bytes += len(data) + MESSAGE_RECORD_BYTES
        self.messages += 1
        return data

    def event(self, log_time_ns: int, level: int, message: str, name: str = "boomd") -> None:
        self.write("/boomd/log", log_time_ns, log_message(log_time_ns, level, message, name))

    def maybe_flush(self, ahead_s: float = 0.0) -> None:
        """Finish the chunk on the timer (crash safety) or once it holds chunk_size bytes, and rotate
        when the file is due. Called every `ahead_s` (the caller's period, wall seconds), it flushes
        when waiting for the next call would leave data older than flush_interval_s unwritten: what
        a SIGKILL can lose."""
        now = time.monotonic()
        if now + ahead_s - self._last_flush >= self.flush_interval_s or self._chunk_bytes >= self.chunk_size:
            self._writer.flush()
            self._last_flush = now
            self._chunk_bytes = 0
        # Rotation on every call, not only after a timed flush: a run faster than real time (lock step)
        # flushes rarely by the wall clock, and its files grew far past rotate_mb.
        if self._stream.tell() >= self.rotate_bytes or now - self._opened_at >= self.rotate_s:
            self._writer.finish()
            self._stream.close()
            self._open()
            self._prune()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._stream.close()
            self._writer = None


def prune_logs(directory: str | Path, keep_bytes: float = 0.0, keep_s: float = 0.0, keep_runs: int = 0,
               prefix: str = "boomd", spare=()) -> list[Path]:
    """Remove the oldest `<prefix>-*.mcap` files of `directory` while together they take more than
    `keep_bytes`, while they are older than `keep_s`, or while they belong to more than `keep_runs`
    runs (a run: the files that differ only in their rotation number); 0 = no such limit. Files in
    `spare` (the one being written) stay. Returns the files removed."""
    directory = Path(directory)
    spare = {Path(p).resolve() for p in spare}
    found = []
    for p in directory.glob(f"{prefix}-*.mcap"):
        try:
            st = p.stat()
        except OSError:
            continue
        found.append((st.st_mtime, st.st_size, p))
    found.sort()
    total = sum(size for _, size, _ in found)
    newest_run: dict[str, float] = {}
    for mtime, _, p in found:
        newest_run[p.stem.rsplit("-", 1)[0]] = mtime
    kept_runs = set(sorted(newest_run, key=newest_run.get)[-keep_runs:]) if keep_runs > 0 else set(newest_run)
    now = time.time()
    removed = []
    for mtime, size, p in found:
        if p.resolve() in spare:
            continue
        if ((keep_bytes > 0 and total > keep_bytes) or (keep_s > 0 and now - mtime > keep_s)
                or p.stem.rsplit("-", 1)[0] not in kept_runs):
            try:
                p.unlink()
            except OSError:
                continue
            total -= size
            removed.append(p)
    return removed


# --- reading -----------------------------------------------------------------------------

@dataclass(frozen=True)
class LogMessage:
    topic: str
    schema: str
    log_time_ns: int
    data: dict


RECORD_SIZE_LIMIT = 1 << 30  # bytes; a longer record is garbage (a cut file read past its end)


@dataclass
class LogContents:
    messages: list[LogMessage]
    metadata: dict[str, dict[str, str]]
    truncated: bool  # the file ended inside a record or without its footer
    size_bytes: int = 0
    whole_bytes: int = 0  # where the last whole message's record ends: what follows was lost (truncated)
    cut_reason: str = ""  # the reader's error at the cut
    undecodable: int = 0  # messages that are not JSON

    def topic(self, topic: str) -> list[dict]:
        return [m.data for m in self.messages if m.topic == topic]

    @property
    def lost_bytes(self) -> int:
        return self.size_bytes - self.whole_bytes if self.truncated else 0


def leading_metadata(stream) -> dict[str, dict[str, str]]:
    """The metadata records before the first chunk (McapLog writes them right after the header),
    read without reading on through the file."""
    out: dict[str, dict[str, str]] = {}
    try:
        for record in StreamReader(stream, emit_chunks=True, record_size_limit=RECORD_SIZE_LIMIT).records:
            if isinstance(record, Metadata):
                out[record.name] = dict(record.metadata)
            elif isinstance(record, (Chunk, Message)):
                break
    except (McapError, struct.error):
        pass
    return out


def read_log(path: str | Path, topics=None) -> LogContents:
    """Every whole message of an MCAP file, also of one cut short by a crash. `topics` (a set of
    names) decodes only those messages: a long run logs ~100 raw frames a cycle.

    Messages come from the mcap library's front-to-back reader in file order
    (`NonSeekingReader.iter_messages(log_time_order=False)`): the seeking reader that
    `make_reader` picks for a file starts at the footer, which a killed daemon never wrote, and
    in log-time order the non-seeking one sorts the whole file before the first message."""
    messages: list[LogMessage] = []
    size = os.path.getsize(path)
    whole, cut, undecodable = 0, "", 0
    with open(path, "rb") as f:
        metadata = leading_metadata(f)
        f.seek(0)
        reader = NonSeekingReader(f, record_size_limit=RECORD_SIZE_LIMIT)
        try:
            for schema, channel, record in reader.iter_messages(topics=topics, log_time_order=False):
                whole = f.tell()
                try:
                    data = json.loads(record.data)
                except ValueError:
                    undecodable += 1
                    continue
                messages.append(LogMessage(channel.topic, schema.name if schema else "", record.log_time, data))
            whole = size
        except (McapError, struct.error) as exc:  # the cut: a record that ends past the file's end
            cut = f"{type(exc).__name__}: {exc}".rstrip(": ")
    return LogContents(messages, metadata, bool(cut), size, whole, cut, undecodable)


def read_logs(paths) -> Iterator[LogContents]:
    for p in paths:
        yield read_log(p)
