"""The hole-seeking task as the paper defines it (SPEC §3): errors, observations, reward,
the kinematic transition and the metrics. Environments, the evaluator, training and the daemon
all build on these functions, so the task is written down once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boomd.config import packaged_rate_hz
from boomd.errors import ValidationError
from boomd.kinematics import Pose, forward
from boomd.model import BoomModel

CONTROL_HZ = packaged_rate_hz()  # the default control rate (the packaged daemon config's timing.rate_hz)
HORIZON = 600
ALIGN_TOL_MM = 10.0
MOVING_FRACTION = 0.01  # a joint "moves" in a step when |a_j| > 1 % of a_max_j
# Where a training episode starts (sim_bridge.envs.start_postures): home, uniformly random in the ranges,
# half of each ("mixed"), or "near": half as mixed, half from just off a posture that reaches the target,
# so the critic sees the last centimetres and millimetres too (the evaluation always starts from home).
STARTS = ("home", "random", "mixed", "near")


@dataclass
class HoleErrors:
    """δ_current and δ_preview in mm, δ_angle (dimensionless), for one posture or a batch."""

    current_mm: np.ndarray
    preview_mm: np.ndarray
    angle: np.ndarray

    @property
    def current_norm_mm(self):
        return np.linalg.norm(self.current_mm, axis=-1)

    @property
    def preview_norm_mm(self):
        return np.linalg.norm(self.preview_mm, axis=-1)


def hole_errors(pose: Pose, collar_mm, toe_mm, xp=np) -> HoleErrors:
    axis = toe_mm - collar_mm
    length = xp.sqrt((axis * axis).sum(-1))
    preview = pose.preview_point_mm(length)
    return HoleErrors(pose.tip_mm - collar_mm, preview - toe_mm, pose.direction - axis / length[..., None])


def paper_reward(current_mm, preview_mm, rates, xp=np):
    """r = −3‖δ_current‖ − 3‖δ_preview‖ − 0.005‖a‖, distances in metres, a in rad/s and mm/s."""
    def norm(x):
        return xp.sqrt((x * x).sum(-1))
    return -3.0 * norm(current_mm) / 1000.0 - 3.0 * norm(preview_mm) / 1000.0 - 0.005 * norm(rates)


# --- observations -------------------------------------------------------------------------

JOINT_PARTS = ("dh", "cart")
TASK_PARTS = ("preview", "nonpreview")
REPRESENTATIONS = tuple(f"{j}-{t}" for j in JOINT_PARTS for t in TASK_PARTS)
CART_SCALE_MM = 5000.0
# Each scaling's extra task inputs clip(k·δ[m], ±1), one set of six per gain k. "precision" keeps a
# signal at cm and mm scale; "centimetre" at dm and cm scale only: an input that steps from −1 to 1
# within ±1 mm lets a policy's gain near the hole grow past what one control step can use (DSAC-T's
# command reverses on every other step at 5e4 iterations with "precision": results/factors)
# "coarse" (gains 3 and 30) has no input that steps within ±3 cm: a probe there settled without chatter.
SCALING_GAINS = {"paper": (), "precision": (100.0, 1000.0), "centimetre": (10.0, 100.0), "coarse": (3.0, 30.0)}
SCALINGS = tuple(SCALING_GAINS)


@dataclass(frozen=True)
class ObservationLayout:
    """What a policy sees, and how it is scaled; recorded in every exported policy.

    Joint part: `dh` = the 8 joint variables scaled to [−1, 1] over their ranges; `cart` = the
    origins of frames 1…8 in mm / 5000. Task part: δ_current and δ_preview (or δ_angle) in
    metres (δ_angle as is). `precision` scaling appends clip(100·δ) and clip(1000·δ), `centimetre` clip(10·δ) and clip(100·δ), `coarse` clip(3·δ) and clip(30·δ).
    """

    representation: str = "dh-preview"
    scaling: str = "precision"
    # The rate command sent last cycle, over a_max: with valve lag and dead time the boom still acts
    # on it, so a policy that sees it can tell a joint about to move from one held by the deadband.
    previous_command: bool = False
    # How far the bit is behind the face plane (face_plane_x_mm), in m and clip(100·gap): the plane
    # depends on where the seek began, which nothing else in the observation tells; a policy that
    # must stay behind it has to see it (the runtime knows it: the plan's collar, the seek's start).
    face_gap: bool = False

    def __post_init__(self):
        if self.representation not in REPRESENTATIONS:
            raise ValidationError("observation.representation", f"{self.representation!r} is not one of {', '.join(REPRESENTATIONS)}")
        if self.scaling not in SCALINGS:
            raise ValidationError("observation.scaling", f"{self.scaling!r} is not one of {', '.join(SCALINGS)}")

    @property
    def joints(self) -> str:
        return self.representation.split("-")[0]

    @property
    def task(self) -> str:
        return self.representation.split("-")[1]

    @property
    def gains(self) -> tuple:
        return SCALING_GAINS[self.scaling]

    @property
    def dim(self) -> int:
        joints = 8 if self.joints == "dh" else 24
        task = 6 * (1 + len(self.gains))
        return joints + task + (8 if self.previous_command else 0) + (2 if self.face_gap else 0)

    def names(self) -> list[str]:
        if self.joints == "dh":
            out = [f"q{j + 1}_scaled" for j in range(8)]
        else:
            out = [f"o{j + 1}_{c}_scaled" for j in range(8) for c in "xyz"]
        second = "preview" if self.task == "preview" else "angle"
        base = [f"d_current_{c}_m" for c in "xyz"] + [f"d_{second}_{c}" + ("_m" if second == "preview" else "") for c in "xyz"]
        out += base
        for gain in self.gains:
            out += [f"clip{gain:g}_{n}" for n in base]
        if self.previous_command:
            out += [f"u{j + 1}_prev_scaled" for j in range(8)]
        if self.face_gap:
            out += ["face_gap_m", "clip100_face_gap"]
        return out

    def to_dict(self) -> dict:
        return {"representation": self.representation, "scaling": self.scaling, "previous_command": self.previous_command,
                "face_gap": self.face_gap, "dim": self.dim, "names": self.names()}

    @classmethod
    def from_dict(cls, data: dict) -> "ObservationLayout":
        layout = cls(data["representation"], data["scaling"], bool(data.get("previous_command", False)),
                     bool(data.get("face_gap", False)))
        if "dim" in data and int(data["dim"]) != layout.dim:
            raise ValidationError("observation.dim", f"{data['dim']} does not match {layout.dim} for {layout.representation}/{layout.scaling}")
        return layout

    def build(self, model: BoomModel, q, collar_mm, toe_mm, xp=np, pose: Pose | None = None, previous=None,
              face_x_mm=None):
        """Observation (..., dim) for postures q and targets; float64 numpy (or xp tensors). `previous`:
        the last sent rates (joint units), for a layout with `previous_command` (zero when not given);
        `face_x_mm`: the seek's face plane (face_plane_x_mm), for a layout with `face_gap`."""
        pose = pose if pose is not None else forward(model, q, xp)
        err = hole_errors(pose, collar_mm, toe_mm, xp)
        if self.joints == "dh":
            lo, hi = _c(model.q_min, q, xp), _c(model.q_max, q, xp)
            joints = (2.0 * q - (lo + hi)) / (hi - lo)
        else:
            origins = pose.joint_origins_mm / CART_SCALE_MM
            joints = origins.reshape(origins.shape[:-2] + (24,))
        second = err.preview_mm / 1000.0 if self.task == "preview" else err.angle
        task = _cat([err.current_mm / 1000.0, second], xp)
        parts = [joints, task]
        parts += [xp.clip(gain * task, -1.0, 1.0) for gain in self.gains]
        if self.previous_command:
            a_max = _c(model.a_max, q, xp)
            parts.append(q * 0.0 if previous is None else previous / a_max)
        if self.face_gap:
            if face_x_mm is None:
                raise ValueError("this observation layout has face_gap: build() needs the seek's face plane (face_x_mm)")
            gap = (face_x_mm - pose.tip_mm[..., 0]) / 1000.0
            parts.append(xp.stack([gap, xp.clip(100.0 * gap, -1.0, 1.0)], -1))
        return _cat(parts, xp)


def _c(values, like, xp):
    return np.asarray(values, dtype=float) if xp is np else xp.as_tensor(values, dtype=like.dtype, device=like.device)


def _cat(parts, xp):
    return np.concatenate(parts, -1) if xp is np else xp.cat(parts, -1)


# --- the transition -----------------------------------------------------------------------

class KinematicBoom:
    """The paper's transition q ← clip(q + a/f, range): the boom as the MDP sees it."""

    def __init__(self, model: BoomModel, control_hz: float = CONTROL_HZ):
        self.model = model
        self.dt = 1.0 / control_hz
        self.q = model.home.copy()

    def reset(self, q) -> np.ndarray:
        self.q = self.model.clip(np.asarray(q, dtype=float)).copy()
        return self.q.copy()

    def step(self, rates) -> np.ndarray:
        self.q = self.model.clip(self.q + np.asarray(rates, dtype=float) * self.dt)
        return self.q.copy()


# --- metrics ------------------------------------------------------------------------------

@dataclass
class EpisodeMetrics:
    current_mm: float
    preview_mm: float
    steps_to_align: int | None
    moving_steps_per_joint: np.ndarray
    steps_to_precision: int | None = None  # as steps_to_align, at the daemon's precision tolerances
    sign_reversals_per_joint: np.ndarray | None = None  # command sign changes (moving steps only)
    face_overshoot_mm: float = 0.0  # how far the bit went past the face plane before the collar was reached

    @property
    def aligned(self) -> bool:
        return self.steps_to_align is not None

    @property
    def moving_steps_integrated(self) -> int:
        return int(self.moving_steps_per_joint.max())

    @property
    def moving_steps_hierarchical(self) -> int:
        return int(self.moving_steps_per_joint.sum())


def steps_to_align(current_norm_mm, preview_norm_mm, tol_mm: float = ALIGN_TOL_MM,
                   toe_tol_mm: float | None = None) -> int | None:
    """The first step count t after which both errors stay ≤ tol to the end; None if never.

    current_norm_mm[t-1] is the error after step t; t = 0 means aligned from the start.
    `toe_tol_mm` (default: tol_mm) is the preview error's own tolerance.
    """
    toe_tol_mm = tol_mm if toe_tol_mm is None else toe_tol_mm
    within = (np.asarray(current_norm_mm) <= tol_mm) & (np.asarray(preview_norm_mm) <= toe_tol_mm)
    if within.size == 0 or not within[-1]:
        return None
    outside = np.flatnonzero(~within)
    return int(outside[-1] + 1) + 1 if outside.size else 1


def sign_reversals(rates, a_max) -> np.ndarray:
    """Per joint, how often the command reversed direction (steps below the moving threshold skipped)."""
    rates = np.asarray(rates, float)
    counts = np.zeros(rates.shape[1], dtype=int)
    for j in range(rates.shape[1]):
        moving = rates[np.abs(rates[:, j]) > MOVING_FRACTION * a_max[j], j]
        counts[j] = int(np.count_nonzero(np.diff(np.sign(moving)) != 0))
    return counts


def face_plane_x_mm(collar_x_mm, start_tip_x_mm, xp=np):
    """The face plane a seek must keep the bit behind until the collar is reached: x = the collar's x,
    or the bit's x when the seek began if it began past that (it starts at the last hole, on the face)."""
    return xp.maximum(collar_x_mm, start_tip_x_mm)


def seek_start_tip_x_mm(model: BoomModel, q, unknown: float) -> float:
    """The bit's x where a seek begins (the face plane's second term); `unknown` where the posture is not
    known (no feedback yet): each caller says what that means for it."""
    q = np.asarray(q, float)
    return float(forward(model, q).tip_mm[0]) if np.all(np.isfinite(q)) else float(unknown)


def face_overshoot_mm(tip_x_mm, current_norm_mm, collar_x_mm: float, start_tip_x_mm: float,
                      reached_mm: float = ALIGN_TOL_MM) -> float:
    """How far the bit went past the face plane x = collar x (beyond where it already was when the
    hole started) while still more than `reached_mm` from the collar: ≥ 0, the rock it would touch."""
    tip_x_mm, current = np.asarray(tip_x_mm, float), np.asarray(current_norm_mm, float)
    reached = np.flatnonzero(current <= reached_mm)
    before = tip_x_mm[: reached[0]] if reached.size else tip_x_mm
    if before.size == 0:
        return 0.0
    return float(max(0.0, before.max() - face_plane_x_mm(collar_x_mm, start_tip_x_mm)))


def episode_metrics(current_norm_mm, preview_norm_mm, rates, a_max, tol_mm: float = ALIGN_TOL_MM,
                    start_within: bool = False, precision_mm: tuple[float, float] | None = None,
                    tip_x_mm=None, collar_x_mm: float | None = None, start_tip_x_mm: float | None = None) -> EpisodeMetrics:
    """Metrics of one episode from per-step error norms (after each step) and applied rates;
    with `precision_mm` (collar, toe) the steps to precision, with the bit's x per step the face overshoot."""
    a_max = np.asarray(a_max)
    moving = (np.abs(np.asarray(rates)) > MOVING_FRACTION * a_max).sum(0)
    align = steps_to_align(current_norm_mm, preview_norm_mm, tol_mm)
    if align == 1 and start_within and moving.max() == 0:
        align = 0
    precise = None if precision_mm is None else steps_to_align(current_norm_mm, preview_norm_mm, *precision_mm)
    overshoot = 0.0
    if tip_x_mm is not None and collar_x_mm is not None:
        overshoot = face_overshoot_mm(tip_x_mm, current_norm_mm, collar_x_mm,
                                      tip_x_mm[0] if start_tip_x_mm is None else start_tip_x_mm)
    return EpisodeMetrics(float(current_norm_mm[-1]), float(preview_norm_mm[-1]), align, moving, precise,
                          sign_reversals(rates, a_max), overshoot)
