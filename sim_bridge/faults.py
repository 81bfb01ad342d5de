"""Fault injection scripted by simulated time (SPEC §9), in exactly this YAML shape:

    faults:
      - at_s: 12.5          # seconds of simulated time since the run started
        kind: node_silent   # see KINDS
        joint: 5            # 1..8, for the kinds that act on one joint
        duration_s: 2.0     # omitted: until the end of the run
        # kind-specific keys: noise (rad or mm), drift_per_s, delay_ms, rate_hz, offset, skip

An unknown kind or key, a missing key or a bad value is refused with its position in the file
(`faults[2].kind`, and the line). The joint nodes ask the script what is active at each instant.

KINDS is the one table of the fault vocabulary: each kind's joint rule, its keys, and the
daemon's FaultCode that names what it finds (the DBC's value table; None where the daemon is
right not to fault). The daemon tests inject these same kinds through these same nodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from boomd import validate as v
from boomd.errors import ValidationError
from boomd.yamlfile import load_yaml_document

# kind -> (joint: "required" | "optional" | "refused", the kind-specific keys it needs,
#          the daemon's FaultCode for it: what it finds while the boom is driven)
KINDS: dict[str, tuple[str, tuple[str, ...], str | None]] = {
    "node_silent": ("required", (), "FEEDBACK_SILENT"),  # the node sends no feedback
    "frozen_counter": ("required", (), "FEEDBACK_FROZEN_COUNTER"),  # feedback keeps coming, its alive counter stops
    "counter_skip": ("required", ("skip",), "FEEDBACK_COUNTER_SKIP"),  # the counter advances by `skip` a frame
    "bad_crc": ("required", (), "FEEDBACK_BAD_CRC"),  # feedback with a wrong CRC
    "second_sender": ("required", ("offset",), "FEEDBACK_COUNTER_SKIP"),  # another node on the joint's id (valid
    # CRC, its own counter) reading the position + offset: its counters interleave (skips or repeats)
    "stale_position": ("required", (), "STALE_POSITION"),  # the reading freezes (counter and CRC stay fresh)
    "noise_burst": ("required", ("noise",), "FEEDBACK_JUMP"),  # Gaussian noise of this σ (rad or mm) on the position
    "stuck_joint": ("required", (), "MOTION_DISAGREES"),  # the joint does not move whatever the valve is told
    "encoder_drift": ("required", ("drift_per_s",), "MOTION_DISAGREES"),  # the reading drifts (rad/s or mm/s)
    "position_jump": ("required", ("offset",), "FEEDBACK_JUMP"),  # the reading steps by offset (rad or mm) and stays
    "overspeed": ("required", (), "FEEDBACK_JUMP"),  # the velocity signal reads 5 · a_max
    "out_of_range": ("required", (), "FEEDBACK_OUT_OF_RANGE"),  # the reading lies 10 % of the range past its top
    "node_fault": ("required", (), "NODE_FAULT"),  # the node reports Fault in its status
    "delay": ("optional", ("delay_ms",), "FEEDBACK_SILENT"),  # feedback frames leave late (all nodes without joint):
    # seen only as the gap when it starts, and only when longer than feedback.max_age_ms
    "bus_flood": ("refused", ("rate_hz",), None),  # frames with foreign identifiers at this rate
}
SPECIFIC_KEYS = ("noise", "drift_per_s", "delay_ms", "rate_hz", "offset", "skip")
COMMON_KEYS = ("at_s", "kind", "joint", "duration_s")


@dataclass(frozen=True)
class Fault:
    at_s: float
    kind: str
    joint: int | None = None  # 1..8
    duration_s: float | None = None
    noise: float = 0.0
    drift_per_s: float = 0.0
    delay_ms: float = 0.0
    rate_hz: float = 0.0
    offset: float = 0.0
    skip: int = 0

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.at_s + self.duration_s

    def active(self, t: float) -> bool:
        return self.at_s <= t < self.end_s

    def on_joint(self, j: int) -> bool:
        """j is 0-based; a fault without a joint acts on every node."""
        return self.joint is None or self.joint - 1 == j

    def describe(self) -> str:
        where = f" joint {self.joint}" if self.joint else ""
        extra = "".join(f" {k}={getattr(self, k):g}" for k in SPECIFIC_KEYS if k in KINDS[self.kind][1])
        until = "end" if self.duration_s is None else f"{self.end_s:g} s"
        return f"{self.kind}{where}{extra} from {self.at_s:g} s to {until}"

    def to_dict(self) -> dict:
        out = {"at_s": self.at_s, "kind": self.kind}
        if self.joint is not None:
            out["joint"] = self.joint
        if self.duration_s is not None:
            out["duration_s"] = self.duration_s
        for key in KINDS[self.kind][1]:
            out[key] = getattr(self, key)
        return out


def _lines(root: yaml.Node | None) -> list[dict[str, int]]:
    """For each fault entry, the 1-based line of each of its keys (and of the entry, under '')."""
    out: list[dict[str, int]] = []
    if not isinstance(root, yaml.MappingNode):
        return out
    for key, value in root.value:
        if key.value == "faults" and isinstance(value, yaml.SequenceNode):
            for item in value.value:
                lines = {"": item.start_mark.line + 1}
                if isinstance(item, yaml.MappingNode):
                    for k, _ in item.value:
                        lines[str(k.value)] = k.start_mark.line + 1
                out.append(lines)
    return out


def parse_faults(data, source: str = "faults.yaml", lines: list[dict[str, int]] | None = None) -> list[Fault]:
    lines = lines or []
    if data is None:
        data = {"faults": []}
    v.mapping(data, source, {"faults"})
    entries = data["faults"]
    if entries is None:
        return []
    if not isinstance(entries, list):
        raise ValidationError(f"{source}: faults", f"expected a list of faults, got {type(entries).__name__} {v.shown(entries)}")
    faults = []
    for i, entry in enumerate(entries):
        where = lines[i] if i < len(lines) else {}
        try:
            faults.append(_parse_one(entry, f"{source}: faults[{i}]"))
        except ValidationError as exc:
            key = exc.path.rsplit("].", 1)[-1].split(".")[0] if "]." in exc.path else ""
            line = where.get(key) or where.get("")
            if line:
                raise ValidationError(exc.path, f"{str(exc)[len(exc.path) + 2:]} (line {line})") from None
            raise
    return sorted(faults, key=lambda f: f.at_s)


def _parse_one(entry, path: str) -> Fault:
    if not isinstance(entry, dict):
        raise ValidationError(path, f"expected a mapping with at_s and kind, got {v.shown(entry)}")
    unknown = sorted(set(map(str, entry)) - set(COMMON_KEYS) - set(SPECIFIC_KEYS))
    if unknown:
        raise ValidationError(f"{path}.{v.cut(unknown[0])}", f"unknown key (allowed: {', '.join(COMMON_KEYS + SPECIFIC_KEYS)})")
    for key in ("at_s", "kind"):
        if key not in entry:
            raise ValidationError(f"{path}.{key}", "missing key")
    kind = entry["kind"]
    if not isinstance(kind, str) or kind not in KINDS:
        raise ValidationError(f"{path}.kind", f"unknown kind {v.shown(kind)} (one of: {', '.join(KINDS)})")
    joint_rule, specific, _ = KINDS[kind]
    for key in SPECIFIC_KEYS:
        if key in entry and key not in specific:
            raise ValidationError(f"{path}.{key}", f"not a key of kind {kind} (its keys: {', '.join(COMMON_KEYS[:2] + (() if joint_rule == 'refused' else ('joint',)) + ('duration_s',) + specific)})")
    for key in specific:
        if key not in entry:
            raise ValidationError(f"{path}.{key}", f"missing key (kind {kind} needs it)")
    kw: dict = {"kind": kind, "at_s": v.number(entry["at_s"], f"{path}.at_s", 0.0)}
    if "joint" in entry:
        if joint_rule == "refused":
            raise ValidationError(f"{path}.joint", f"kind {kind} acts on the whole bus, not on one joint")
        value = entry["joint"]
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 8:
            raise ValidationError(f"{path}.joint", f"expected a joint number 1..8, got {v.shown(value)}")
        kw["joint"] = value
    elif joint_rule == "required":
        raise ValidationError(f"{path}.joint", f"missing key (kind {kind} acts on one joint, 1..8)")
    if "duration_s" in entry and entry["duration_s"] is not None:
        duration = v.number(entry["duration_s"], f"{path}.duration_s", 0.0)
        if duration <= 0:
            raise ValidationError(f"{path}.duration_s", "must be positive (omit it for 'until the end of the run')")
        kw["duration_s"] = duration
    if "noise" in specific:
        kw["noise"] = v.number(entry["noise"], f"{path}.noise", 0.0)
    if "drift_per_s" in specific:
        kw["drift_per_s"] = v.number(entry["drift_per_s"], f"{path}.drift_per_s")
    if "delay_ms" in specific:
        kw["delay_ms"] = v.number(entry["delay_ms"], f"{path}.delay_ms", 0.0, 10_000.0)
    if "rate_hz" in specific:
        kw["rate_hz"] = v.number(entry["rate_hz"], f"{path}.rate_hz", 0.0, 20_000.0)
    if "offset" in specific:
        kw["offset"] = v.number(entry["offset"], f"{path}.offset", -10_000.0, 10_000.0)
    if "skip" in specific:
        skip = entry["skip"]
        if isinstance(skip, bool) or not isinstance(skip, int) or not 1 <= skip <= 15:
            raise ValidationError(f"{path}.skip", f"expected a counter advance 1..15, got {v.shown(skip)}")
        kw["skip"] = skip
    return Fault(**kw)


def load_faults(path: str | Path) -> list[Fault]:
    data, root = load_yaml_document(path, "fault script")
    return parse_faults(data, str(path), _lines(root))


class FaultScript:
    """What is active when. All times are simulated seconds since the run started."""

    def __init__(self, faults: list[Fault] | None = None):
        self.faults = list(faults or [])

    def __bool__(self) -> bool:
        return bool(self.faults)

    def _active(self, kind: str, j: int | None, t: float) -> list[Fault]:
        return [f for f in self.faults if f.kind == kind and f.active(t) and (j is None or f.on_joint(j))]

    def has(self, kind: str, j: int, t: float) -> bool:
        return bool(self._active(kind, j, t))

    def noise_sigma(self, j: int, t: float) -> float:
        return max((f.noise for f in self._active("noise_burst", j, t)), default=0.0)

    def drift(self, j: int, t: float) -> float:
        """The reading's offset now: the drift accumulated since each active drift fault began."""
        return sum(f.drift_per_s * (t - f.at_s) for f in self._active("encoder_drift", j, t))

    def offset(self, kind: str, j: int, t: float) -> float | None:
        """The offset of the active fault of this kind on joint j (position_jump, second_sender), or None."""
        active = self._active(kind, j, t)
        return active[0].offset if active else None

    def skip(self, j: int, t: float) -> int:
        """How far the alive counter advances per frame (counter_skip), 1 when no skip is active."""
        return max((f.skip for f in self._active("counter_skip", j, t)), default=1)

    def delay_s(self, j: int, t: float) -> float:
        return max((f.delay_ms for f in self._active("delay", j, t)), default=0.0) / 1000.0

    def flood_rate_hz(self, t: float) -> float:
        return sum(f.rate_hz for f in self._active("bus_flood", None, t))

    def transitions(self) -> list[tuple[float, str, Fault]]:
        """(time, 'start' | 'end', fault), in time order, for event logs."""
        out = [(f.at_s, "start", f) for f in self.faults]
        out += [(f.end_s, "end", f) for f in self.faults if f.duration_s is not None]
        return sorted(out, key=lambda x: x[0])
