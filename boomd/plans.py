"""Drill plans: the hole list the evaluator, the daemon and the demo all read.

Also the face geometry of SPEC §2, the generator of the default plan and the sampler of
training targets, so the hole distribution is written down once.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from boomd import validate as v
from boomd.errors import ValidationError
from boomd.model import BoomModel
from boomd.yamlfile import load_yaml_file

HOLE_KINDS = ("contour", "lifter", "stoping", "cut")
MIN_HOLE_MM = 500.0
MAX_HOLE_MM = 6000.0
DEFAULT_PLAN_NAME = "face-6x6-default"
MAX_HOLE_ID_CHARS = 64  # ids travel into status lines, logs and systemd's STATUS= field
MAX_PLAN_NAME_CHARS = 120


@dataclass(frozen=True)
class Hole:
    id: str
    collar_mm: np.ndarray
    toe_mm: np.ndarray
    kind: str | None = None

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(self.toe_mm - self.collar_mm))

    @property
    def direction(self) -> np.ndarray:
        return (self.toe_mm - self.collar_mm) / self.length_mm

    def to_dict(self) -> dict:
        out = {"id": self.id}
        if self.kind:
            out["kind"] = self.kind
        out["collar_mm"] = [round(float(x), 1) for x in self.collar_mm]
        out["toe_mm"] = [round(float(x), 1) for x in self.toe_mm]
        return out


PLAN_FRAMES = ("boom_base", "tunnel")  # a plan's `frame:`; a tunnel-frame plan needs the rig's pose
RIG_POSE_KEYS = ("x_mm", "y_mm", "z_mm", "yaw_deg", "pitch_deg", "roll_deg")
RIG_POSITION_LIMIT_MM = 1e7  # 10 km of tunnel from its survey origin


@dataclass(frozen=True)
class RigPose:
    """Where the boom base sits in the tunnel's frame: p_tunnel = position + R · p_base with
    R = Rz(yaw) · Ry(pitch) · Rx(roll) (the rig's heading, then its pitch and roll on the floor)."""

    x_mm: float = 0.0
    y_mm: float = 0.0
    z_mm: float = 0.0
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0

    @property
    def position_mm(self) -> np.ndarray:
        return np.array([self.x_mm, self.y_mm, self.z_mm])

    @property
    def rotation(self) -> np.ndarray:
        """Boom-base axes in tunnel coordinates (columns)."""
        cy, sy = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        cp, sp = math.cos(math.radians(self.pitch_deg)), math.sin(math.radians(self.pitch_deg))
        cr, sr = math.cos(math.radians(self.roll_deg)), math.sin(math.radians(self.roll_deg))
        rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        return rz @ ry @ rx

    def to_base(self, point_tunnel_mm) -> np.ndarray:
        return self.rotation.T @ (np.asarray(point_tunnel_mm, float) - self.position_mm)

    def to_tunnel(self, point_base_mm) -> np.ndarray:
        return self.position_mm + self.rotation @ np.asarray(point_base_mm, float)

    def describe(self) -> str:
        return ", ".join(f"{k} {getattr(self, k):g}" for k in RIG_POSE_KEYS)


def parse_rig_pose(data, path: str) -> RigPose | None:
    """The daemon config's `rig_pose:` (null: none; plans must then be in the boom base frame)."""
    if data is None:
        return None
    v.mapping(data, path, set(RIG_POSE_KEYS))
    limits = {"x_mm": RIG_POSITION_LIMIT_MM, "y_mm": RIG_POSITION_LIMIT_MM, "z_mm": RIG_POSITION_LIMIT_MM,
              "yaw_deg": 180.0, "pitch_deg": 90.0, "roll_deg": 180.0}
    return RigPose(**{k: v.number(data[k], f"{path}.{k}", -limits[k], limits[k]) for k in RIG_POSE_KEYS})


@dataclass(frozen=True)
class Plan:
    name: str
    holes: tuple[Hole, ...]
    source: str = ""

    def __len__(self) -> int:
        return len(self.holes)

    def hole(self, hole_id: str) -> Hole:
        for hole in self.holes:
            if hole.id == hole_id:
                return hole
        raise ValidationError(self.source or self.name, f"no hole with id {v.shown(hole_id)}")

    def kinds(self) -> Counter:
        return Counter(h.kind or "unspecified" for h in self.holes)

    def to_yaml(self) -> str:
        doc = {"name": self.name, "frame": "boom_base", "units": "mm", "holes": [h.to_dict() for h in self.holes]}
        return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120)


# --- loading and validation -------------------------------------------------------------

def parse_plan(data, source: str, model: BoomModel | None = None, rig_pose: RigPose | None = None) -> Plan:
    """Validate a parsed plan; every message names the hole (by id where it has one). A
    `frame: tunnel` plan is moved to the boom base by `rig_pose` first, then checked the same way."""
    v.mapping(data, source, {"name", "holes"}, {"frame", "units"})
    name = v.label(data["name"], f"{source}.name", MAX_PLAN_NAME_CHARS)
    frame = v.string(data["frame"], f"{source}.frame", PLAN_FRAMES) if "frame" in data else "boom_base"
    if frame == "tunnel" and rig_pose is None:
        raise ValidationError(f"{source}.frame", "a tunnel-frame plan needs the rig's pose: set rig_pose "
                              f"({', '.join(RIG_POSE_KEYS)}) in the daemon config")
    moved = f" (tunnel frame, moved to the boom base by rig_pose {rig_pose.describe()})" if frame == "tunnel" else ""
    if "units" in data:
        v.string(data["units"], f"{source}.units", ("mm",))
    raw = data["holes"]
    if not isinstance(raw, list) or not raw:
        raise ValidationError(f"{source}.holes", "expected a non-empty list of holes")
    addressable = addressable_holes()
    if len(raw) > addressable:
        raise ValidationError(f"{source}.holes", f"{len(raw)} holes, but the protocol's HoleIndex signal "
                              f"addresses at most {addressable} (the DBC); split the plan")
    holes: list[Hole] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(raw):
        label = f"{source}: hole #{i + 1}"  # by position until its id is known to be a fit name
        if isinstance(entry, dict) and "id" in entry:
            label = f"{source}: hole {v.label(entry['id'], f'{label}.id', MAX_HOLE_ID_CHARS)}"
        v.mapping(entry, label, {"id", "collar_mm", "toe_mm"}, {"kind"})
        hole_id = entry["id"]
        if hole_id in seen:
            raise ValidationError(label, f"duplicate id (hole #{seen[hole_id] + 1} has it too)")
        seen[hole_id] = i
        kind = v.string(entry["kind"], f"{label}.kind", HOLE_KINDS) if "kind" in entry else None
        collar = np.array(v.vector(entry["collar_mm"], f"{label}.collar_mm", 3))
        toe = np.array(v.vector(entry["toe_mm"], f"{label}.toe_mm", 3))
        if frame == "tunnel":
            collar, toe = rig_pose.to_base(collar), rig_pose.to_base(toe)
        hole = Hole(hole_id, collar, toe, kind)
        length = hole.length_mm if np.any(toe != collar) else 0.0
        if not MIN_HOLE_MM <= length <= MAX_HOLE_MM:
            raise ValidationError(label, f"hole length {length:.1f} mm is outside {MIN_HOLE_MM:g}…{MAX_HOLE_MM:g} mm")
        if model is not None:
            reason = unreachable_reason(model, hole)
            if reason:
                raise ValidationError(label, f"outside the boom's reach{moved}: {reason}")
        holes.append(hole)
    return Plan(name, tuple(holes), source)


@functools.cache
def addressable_holes() -> int:
    """How many holes the CAN protocol can name: HoleIndex's values below its top one, which
    means "no hole" (read from the DBC through the codec)."""
    from boomd.can import Codec

    return Codec().addressable_holes


def load_plan(path: str | Path | None = None, model: BoomModel | None = None, rig_pose: RigPose | None = None) -> Plan:
    path = Path(path) if path is not None else default_plan_path()
    return parse_plan(load_yaml_file(path, "drill plan"), str(path), model, rig_pose)


def default_plan_path() -> Path:
    return Path(str(resources.files("boomd") / "data" / "plans" / f"{DEFAULT_PLAN_NAME}.yaml"))


# The reach check: a coarse test first (what no posture can reach), then the exact one by the
# IK of boomd.ik; `set_reach_checker` can replace the exact one.
_REACH_CHECKER = None


def set_reach_checker(checker) -> None:
    """Install an exact reach check: checker(model, hole) -> reason string or None."""
    global _REACH_CHECKER
    _REACH_CHECKER = checker


def unreachable_reason(model: BoomModel, hole: Hole) -> str | None:
    reach = coarse_reach_mm(model)
    distance = float(np.linalg.norm(hole.collar_mm))
    if distance > reach:
        return f"collar is {distance:.0f} mm from the swing pivot, the boom reaches at most {reach:.0f} mm"
    if hole.direction[0] <= 0.0:
        return "the hole points away from the face (its x component is not positive)"
    if _REACH_CHECKER is not None:
        return _REACH_CHECKER(model, hole)
    from boomd.ik import reach_reason  # exact: an IK solve inside the joint ranges (about 1 ms)

    return reach_reason(model, hole)


def coarse_reach_mm(model: BoomModel) -> float:
    """An upper bound of the bit's distance from the base origin: every link fully stretched."""
    d_max = np.abs(model.d_offset_mm) + np.where(model.prismatic, np.maximum(abs(model.q_min), abs(model.q_max)), 0.0)
    return float(np.sum(np.abs(model.a_mm)) + np.sum(d_max))


# --- the face of SPEC §2 ----------------------------------------------------------------

@dataclass(frozen=True)
class Face:
    """A horseshoe profile in the base frame: walls at |y| = half_width up to wall_height above the
    floor, then an arch of radius half_width. Heights are above the floor; z = height − pivot."""

    face_x_mm: float = 6800.0
    half_width_mm: float = 3000.0
    wall_height_mm: float = 3000.0
    pivot_height_mm: float = 1800.0
    hole_length_mm: float = 3000.0

    def z(self, height_mm: float) -> float:
        return height_mm - self.pivot_height_mm

    def inner_profile(self, inset_mm: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (y, height) and outward normals at arc-length fraction s∈[0,1] along the
        profile inset by `inset_mm`, from the left wall's foot over the crown to the right wall's."""
        r = self.half_width_mm - inset_mm
        wall = self.wall_height_mm - inset_mm  # foot of the contour: one inset above the floor
        wall_len = self.wall_height_mm - wall + wall  # arch starts at wall_height
        wall_len = self.wall_height_mm - 2 * inset_mm
        arch_len = math.pi * r
        total = 2 * wall_len + arch_len
        dist = np.asarray(s) * total
        pts = np.zeros(dist.shape + (2,))
        nrm = np.zeros(dist.shape + (2,))
        left = dist < wall_len
        right = dist > wall_len + arch_len
        arch = ~left & ~right
        pts[left] = np.stack([np.full(left.sum(), -r), 2 * inset_mm + dist[left]], -1)
        nrm[left] = [-1.0, 0.0]
        ang = math.pi - (dist[arch] - wall_len) / r  # from pi (left) to 0 (right)
        pts[arch] = np.stack([r * np.cos(ang), self.wall_height_mm + r * np.sin(ang)], -1)
        nrm[arch] = np.stack([np.cos(ang), np.sin(ang)], -1)
        pts[right] = np.stack([np.full(right.sum(), r), self.wall_height_mm - (dist[right] - wall_len - arch_len)], -1)
        nrm[right] = [1.0, 0.0]
        return pts, nrm

    def profile_length(self, inset_mm: float) -> float:
        return 2 * (self.wall_height_mm - 2 * inset_mm) + math.pi * (self.half_width_mm - inset_mm)

    def inside(self, y: np.ndarray, h: np.ndarray, margin_mm: float) -> np.ndarray:
        """True where (y, height) lies at least margin_mm inside the profile and above the floor."""
        y, h = np.asarray(y, float), np.asarray(h, float)
        r = self.half_width_mm - margin_mm
        in_walls = (np.abs(y) <= r) & (h >= margin_mm) & (h <= self.wall_height_mm)
        in_arch = (h > self.wall_height_mm) & (np.hypot(y, h - self.wall_height_mm) <= r)
        return in_walls | in_arch


CONTOUR_INSET_MM = 150.0
CONTOUR_SPACING_MM = 700.0
CONTOUR_LOOKOUT_MM = (100.0, 190.0)
LIFTER_HEIGHT_MM = 300.0
LIFTER_DIP_DEG = (5.5, 7.5)
STRAIGHT_CONE_DEG = 0.5
CUT_CENTRE = (0.0, 1700.0)  # y, height above the floor
JITTER_MM = 100.0


def _hole(hole_id, kind, face: Face, y, height, direction) -> Hole:
    collar = np.array([face.face_x_mm, y, face.z(height)])
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    return Hole(hole_id, collar, collar + face.hole_length_mm * direction, kind)


def _contour_direction(normal2d, lookout_mm, face: Face):
    """Along +x, leaning out along the profile normal so the toe ends `lookout_mm` outside."""
    length = face.hole_length_mm
    return np.array([math.sqrt(length**2 - lookout_mm**2), normal2d[0] * lookout_mm, normal2d[1] * lookout_mm]) / length


def _cone_direction(rng, max_deg):
    """A unit vector within max_deg of +x, uniform in angle magnitude and azimuth."""
    tilt = np.deg2rad(rng.uniform(0.0, max_deg))
    azimuth = rng.uniform(0.0, 2 * np.pi)
    return np.array([np.cos(tilt), np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth)])


def _lifter_direction(dip_deg):
    d = np.deg2rad(dip_deg)
    return np.array([np.cos(d), 0.0, -np.sin(d)])


def generate_default_plan(face: Face = Face()) -> Plan:
    """The default plan for the 6 × 6 m face, laid out by the rules of SPEC §2 (no jitter)."""
    holes: list[Hole] = []
    lookout = float(np.mean(CONTOUR_LOOKOUT_MM))
    dip = float(np.mean(LIFTER_DIP_DEG))
    # Contour: from just above the lifters on the left wall, over the crown, down the right wall.
    inset = CONTOUR_INSET_MM
    total = face.profile_length(inset)
    # Leave the bottom 900 mm of each wall to the lifters' corner holes.
    start = (900.0 - 2 * inset) / total
    n_contour = int(math.ceil((1 - 2 * start) * total / CONTOUR_SPACING_MM)) + 1
    s = np.linspace(start, 1 - start, n_contour)
    pts, normals = face.inner_profile(inset, s)
    for k, ((y, h), n) in enumerate(zip(pts, normals)):
        holes.append(_hole(f"C{k + 1:02d}", "contour", face, y, h, _contour_direction(n, lookout, face)))
    # Lifters along the floor, corner to corner, at most one contour spacing apart.
    y_extent = face.half_width_mm - inset
    n_lifters = int(math.ceil(2 * y_extent / 750.0)) + 1
    for k, y in enumerate(np.linspace(-y_extent, y_extent, n_lifters)):
        holes.append(_hole(f"L{k + 1:02d}", "lifter", face, y, LIFTER_HEIGHT_MM, _lifter_direction(dip)))
    # Cut: a 3 × 3 cluster, 250 mm apart, around the cut centre.
    cy, ch = CUT_CENTRE
    cut = [(cy + dy, ch + dh) for dh in (250.0, 0.0, -250.0) for dy in (-250.0, 0.0, 250.0)]
    for k, (y, h) in enumerate(cut):
        holes.append(_hole(f"X{k + 1:02d}", "cut", face, y, h, [1.0, 0.0, 0.0]))
    # Stoping: a 1 m grid inside the contour, clear of the cut and the lifters.
    k = 0
    for h in np.arange(1200.0, 6000.0, 1000.0):
        for y in np.arange(-2000.0, 2001.0, 1000.0):
            if not face.inside(y, h, 700.0):
                continue
            if abs(y - cy) < 700.0 and abs(h - ch) < 700.0:
                continue
            k += 1
            holes.append(_hole(f"S{k:02d}", "stoping", face, y, h, [1.0, 0.0, 0.0]))
    return Plan(DEFAULT_PLAN_NAME, tuple(holes), "generated")


# --- the training-target sampler ---------------------------------------------------------

# Class frequencies follow the default plan's mix.
CLASS_WEIGHTS = {"contour": 0.35, "lifter": 0.15, "stoping": 0.35, "cut": 0.15}
FACE_DISTANCE_MM = (6500.0, 7000.0)


def sample_holes(rng: np.random.Generator, n: int, face: Face = Face(),
                 face_distance_mm: tuple[float, float] = FACE_DISTANCE_MM, prefix: str = "T") -> list[Hole]:
    """Targets from the SPEC §2 distribution: class, the class's direction rule, ±100 mm collar
    jitter, and a face distance drawn per hole (the carrier parks anywhere in the range)."""
    kinds = list(CLASS_WEIGHTS)
    probs = np.array([CLASS_WEIGHTS[k] for k in kinds])
    holes = []
    for i in range(n):
        kind = kinds[rng.choice(len(kinds), p=probs / probs.sum())]
        f = Face(face_x_mm=rng.uniform(*face_distance_mm), half_width_mm=face.half_width_mm,
                 wall_height_mm=face.wall_height_mm, pivot_height_mm=face.pivot_height_mm,
                 hole_length_mm=face.hole_length_mm)
        jitter = rng.uniform(-JITTER_MM, JITTER_MM, 2)
        if kind == "contour":
            (y, h), nrm = (a[0] for a in f.inner_profile(CONTOUR_INSET_MM, np.array([rng.uniform(0.06, 0.94)])))
            # Jitter along the profile only, so the collar stays inside the rock.
            tangent = np.array([nrm[1], -nrm[0]])
            y, h = np.array([y, h]) + jitter[0] * tangent
            direction = _contour_direction(nrm, rng.uniform(*CONTOUR_LOOKOUT_MM), f)
        elif kind == "lifter":
            y = rng.uniform(-(f.half_width_mm - CONTOUR_INSET_MM), f.half_width_mm - CONTOUR_INSET_MM)
            h = LIFTER_HEIGHT_MM + jitter[1]
            direction = _lifter_direction(rng.uniform(*LIFTER_DIP_DEG))
        elif kind == "stoping":
            while True:
                y, h = rng.uniform(-2400.0, 2400.0), rng.uniform(800.0, 5400.0)
                if f.inside(y, h, 600.0):
                    break
            direction = _cone_direction(rng, STRAIGHT_CONE_DEG)
        else:
            y, h = CUT_CENTRE[0] + rng.uniform(-400, 400) + jitter[0], CUT_CENTRE[1] + rng.uniform(-400, 400) + jitter[1]
            direction = _cone_direction(rng, STRAIGHT_CONE_DEG)
        holes.append(_hole(f"{prefix}{i + 1:03d}", kind, f, y, h, direction))
    return holes


def sample_plan(seed: int, n: int, name: str | None = None) -> Plan:
    rng = np.random.default_rng(seed)
    return Plan(name or f"sampled-seed{seed}-n{n}", tuple(sample_holes(rng, n)), "sampled")


def summary(plan: Plan) -> str:
    kinds = plan.kinds()
    parts = ", ".join(f"{kinds[k]} {k}" for k in (*HOLE_KINDS, "unspecified") if kinds.get(k))
    return f"{plan.name}: {len(plan)} holes ({parts})"
