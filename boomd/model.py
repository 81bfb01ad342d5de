"""The boom model: loaded and validated from one YAML file, fingerprinted for later parts.

Every other part (kinematics, MuJoCo model, limits, daemon, training) takes its geometry and
actuator limits from a `BoomModel`; none of them describes the boom a second time.

The file holds the boom's structure (joints, types, order, ranges, a_max and the nominal DH
geometry) and, optionally, one rig's `calibration`: small DH offsets measured on the machine,
added to the nominal values and bounded by `CALIBRATION_TOLERANCE`. A policy is trained for the
structure (`fingerprint`); the kinematics run on the calibrated values (`geometry_fingerprint`).
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from boomd import validate as v
from boomd.errors import ValidationError
from boomd.yamlfile import load_yaml_file

JOINT_TYPES = ("revolute", "prismatic")
_DH_KEYS = ("theta_offset_deg", "d_offset_mm", "a_mm", "alpha_deg")
_JOINT_KEYS = {"name", "type", *_DH_KEYS, "range", "a_max"}
# The largest calibration offset a structure's policy is run with, per DH key (its unit is in the
# key's name). Beyond it the boom is another boom: retrain or export for it.
CALIBRATION_TOLERANCE = {"theta_offset_deg": 0.5, "d_offset_mm": 20.0, "a_mm": 20.0, "alpha_deg": 0.5}


def default_model_path() -> Path:
    return Path(str(resources.files("boomd") / "data" / "boom.yaml"))


@dataclass(frozen=True)
class BoomModel:
    """Joint values q: radians (revolute) and mm (prismatic); rates per second in the same units."""

    name: str
    pivot_height_mm: float
    joint_names: tuple[str, ...]
    prismatic: np.ndarray  # bool (8,)
    theta_offset: np.ndarray  # rad
    d_offset_mm: np.ndarray
    a_mm: np.ndarray
    alpha: np.ndarray  # rad
    q_min: np.ndarray
    q_max: np.ndarray
    a_max: np.ndarray  # rad/s or mm/s
    fingerprint: str  # of the structure (nominal geometry): what a policy file records
    source: str = ""
    parts: tuple[str, ...] = field(default=())
    geometry_fingerprint: str = ""  # of the calibrated values the kinematics use; = fingerprint uncalibrated
    calibration: tuple[tuple[str, str, float], ...] = ()  # (joint, DH key, offset) as given, non-zero only

    @property
    def calibrated(self) -> bool:
        return bool(self.calibration)

    def calibration_summary(self) -> str:
        """One line: the offsets and how close the largest comes to its tolerance."""
        if not self.calibration:
            return "uncalibrated (nominal geometry)"
        worst = max(self.calibration, key=lambda c: abs(c[2]) / CALIBRATION_TOLERANCE[c[1]])
        share = abs(worst[2]) / CALIBRATION_TOLERANCE[worst[1]]
        return (f"calibrated: {len(self.calibration)} DH offsets, the largest {worst[0]}.{worst[1]} {worst[2]:+g} "
                f"({share:.0%} of its tolerance {CALIBRATION_TOLERANCE[worst[1]]:g})")

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def home(self) -> np.ndarray:
        return np.zeros(self.n_joints)

    def units(self) -> list[str]:
        return ["mm" if p else "rad" for p in self.prismatic]

    def check_posture(self, q, what: str = "q") -> np.ndarray:
        """Return q as an array, or raise naming the first joint that is missing or out of range."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n_joints,):
            raise ValidationError(what, f"expected {self.n_joints} joint values, got {q.size}")
        for j, name in enumerate(self.joint_names):
            if not np.isfinite(q[j]):
                raise ValidationError(f"{what}: joint {j + 1} ({name})", f"not a finite value: {q[j]}")
            tol = 1e-9 * max(1.0, abs(self.q_max[j]))
            if q[j] < self.q_min[j] - tol or q[j] > self.q_max[j] + tol:
                lo, hi, unit = self.display_range(j)
                shown = q[j] if self.prismatic[j] else np.rad2deg(q[j])
                raise ValidationError(
                    f"{what}: joint {j + 1} ({name})",
                    f"{shown:g} {unit} is outside its range {lo:g}…{hi:g} {unit}",
                )
        return q

    def display_range(self, j: int) -> tuple[float, float, str]:
        if self.prismatic[j]:
            return float(self.q_min[j]), float(self.q_max[j]), "mm"
        return float(np.rad2deg(self.q_min[j])), float(np.rad2deg(self.q_max[j])), "deg"

    def clip(self, q):
        return np.clip(q, self.q_min, self.q_max)


@functools.cache
def rate_limits() -> tuple[float, ...]:
    """Per joint, the largest rate the protocol's RateSetpoint signal carries (model units/s),
    read from the DBC through the codec: an a_max above it could never be commanded."""
    from boomd.can import N_JOINTS, Codec

    codec = Codec()
    return tuple(codec.rate_limit(j) for j in range(N_JOINTS))


def _fingerprint(name: str, pivot: float, names: list[str], rows: list[tuple]) -> str:
    """sha256 of the canonical JSON of the model's values (not of the file's formatting)."""
    canonical = {
        "name": name,
        "pivot_height_mm": pivot,
        "joints": [
            {"name": n, "type": "prismatic" if r[0] else "revolute", "theta_offset_deg": r[1], "d_offset_mm": r[2],
             "a_mm": r[3], "alpha_deg": r[4], "range": [r[5], r[6]], "a_max": r[7]}
            for n, r in zip(names, rows)
        ],
    }
    return hashlib.sha256(json.dumps(canonical, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def _parse_calibration(data, path: str, names: list[str]) -> tuple[np.ndarray, tuple]:
    """`calibration: {joints: {NAME: {DH key: offset, …}}, note: …}` → offsets (8, 4) in the
    DH keys' units, and the non-zero ones as (joint, key, offset). Each offset within its tolerance."""
    v.mapping(data, path, {"joints"}, {"note"})
    if "note" in data:
        v.string(data["note"], f"{path}.note")
    joints = data["joints"]
    if not isinstance(joints, dict):
        raise ValidationError(f"{path}.joints", f"expected a mapping of joint names, got {v.shown(joints)}")
    offsets = np.zeros((len(names), len(_DH_KEYS)))
    given = []
    for jname, entry in joints.items():
        jpath = f"{path}.joints.{v.cut(str(jname))}"
        if jname not in names:
            raise ValidationError(jpath, f"no joint of that name (joints: {', '.join(names)})")
        v.mapping(entry, jpath, set(), set(_DH_KEYS))
        for k, key in enumerate(_DH_KEYS):
            if key not in entry:
                continue
            limit = CALIBRATION_TOLERANCE[key]
            value = v.number(entry[key], f"{jpath}.{key}")
            if abs(value) > limit:
                raise ValidationError(f"{jpath}.{key}", f"offset {value:g} is beyond the calibration tolerance "
                                      f"±{limit:g}: that is another boom, not a calibration of this one")
            offsets[names.index(jname), k] = value
            if value != 0.0:
                given.append((jname, key, value))
    return offsets, tuple(given)


def parse_model(data, source: str = "boom.yaml") -> BoomModel:
    v.mapping(data, source, {"name", "pivot_height_mm", "joints"}, {"calibration"})
    name = v.string(data["name"], f"{source}.name")
    pivot = v.number(data["pivot_height_mm"], f"{source}.pivot_height_mm", 0.0, 10000.0)
    joints = data["joints"]
    if not isinstance(joints, list) or len(joints) != 8:
        raise ValidationError(f"{source}.joints", f"expected a list of 8 joints, got {len(joints) if isinstance(joints, list) else v.shown(joints)}")
    rows = []
    names: list[str] = []
    parts: list[str] = []
    for i, joint in enumerate(joints):
        path = f"{source}.joints[{i}]"
        v.mapping(joint, path, _JOINT_KEYS, {"part"})
        jname = v.string(joint["name"], f"{path}.name")
        if jname in names:
            raise ValidationError(f"{path}.name", f"duplicate joint name {v.shown(jname)}")
        names.append(jname)
        parts.append(str(joint.get("part", "")))
        jtype = v.string(joint["type"], f"{path}.type", JOINT_TYPES)
        theta = v.number(joint["theta_offset_deg"], f"{path}.theta_offset_deg", -180.0, 180.0)
        d = v.number(joint["d_offset_mm"], f"{path}.d_offset_mm", -20000.0, 20000.0)
        a = v.number(joint["a_mm"], f"{path}.a_mm", -20000.0, 20000.0)
        alpha = v.number(joint["alpha_deg"], f"{path}.alpha_deg", -180.0, 180.0)
        lo, hi = v.vector(joint["range"], f"{path}.range", 2)
        if not lo < hi:
            raise ValidationError(f"{path}.range", f"lower bound {lo:g} must be below upper bound {hi:g}")
        if jtype == "revolute" and (lo < -180.0 or hi > 180.0):
            raise ValidationError(f"{path}.range", f"a revolute range must lie within -180…180 deg, got {lo:g}…{hi:g}")
        if jtype == "prismatic" and lo < 0.0:
            raise ValidationError(f"{path}.range", f"a prismatic range may not start below 0 mm, got {lo:g}")
        if not (lo <= 0.0 <= hi):
            raise ValidationError(f"{path}.range", "the home posture q = 0 must lie inside the range")
        a_max = v.number(joint["a_max"], f"{path}.a_max", 0.0)
        if a_max <= 0.0:
            raise ValidationError(f"{path}.a_max", "must be positive")
        carried = rate_limits()[i]
        if a_max > carried:
            unit = "mm/s" if jtype == "prismatic" else "rad/s"
            raise ValidationError(f"{path}.a_max", f"{a_max:g} {unit} is more than the RateSetpoint of RateCommand{i + 1} "
                                  f"carries ({carried:.6g} {unit} in the DBC); the codec would clamp it")
        rows.append((jtype == "prismatic", theta, d, a, alpha, lo, hi, a_max))
    # The structure fingerprint is this canonical hash of the nominal values, the one policy files
    # store as `boom_fingerprint`. A file exported before the structure/calibration split stores the
    # full-model fingerprint of the uncalibrated boom: the same hash of the same values, so it is
    # accepted unchanged (tests/test_calibration.py checks it on the shipped policy).
    fingerprint = _fingerprint(name, pivot, names, rows)
    calibration: tuple = ()
    if data.get("calibration") is not None:
        offsets, calibration = _parse_calibration(data["calibration"], f"{source}.calibration", names)
        rows = [(r[0], *(np.add(r[1:5], o).tolist()), *r[5:]) for r, o in zip(rows, offsets)]
    geometry_fingerprint = _fingerprint(name, pivot, names, rows) if calibration else fingerprint
    arr = np.array(rows, dtype=float)
    prismatic = arr[:, 0].astype(bool)
    to_si = np.where(prismatic, 1.0, np.pi / 180.0)
    return BoomModel(
        name=name,
        pivot_height_mm=pivot,
        joint_names=tuple(names),
        prismatic=prismatic,
        theta_offset=np.deg2rad(arr[:, 1]),
        d_offset_mm=arr[:, 2],
        a_mm=arr[:, 3],
        alpha=np.deg2rad(arr[:, 4]),
        q_min=arr[:, 5] * to_si,
        q_max=arr[:, 6] * to_si,
        a_max=arr[:, 7],
        fingerprint=fingerprint,
        source=source,
        parts=tuple(parts),
        geometry_fingerprint=geometry_fingerprint,
        calibration=calibration,
    )


def load_model(path: str | Path | None = None) -> BoomModel:
    path = Path(path) if path is not None else default_model_path()
    return parse_model(load_yaml_file(path, "boom model"), str(path))


_DEFAULT: BoomModel | None = None


def default_model() -> BoomModel:
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_model()
    return _DEFAULT
