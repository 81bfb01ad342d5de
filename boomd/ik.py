"""Numerical inverse kinematics of the redundant 8-joint boom (numpy only).

Bounded damped least squares on the 6-vector (bit tip − collar, preview point − toe). The
boom has 8 joints and the hole fixes 5 of them (a point and an axis), so there is a 3-D family
of answers. Each iteration is the minimal-norm Gauss–Newton step measured in *steps of
travel* (joint motion divided by a_max/f), so from the start posture the iterate converges to
a reaching posture near the start in travel time, not an arbitrary one. Joint ranges are an
active set: a joint at a bound that the step would push out is frozen and the step solved
again without it. If the start alone fails, a batch of restarts runs as one numpy batch (a
restart costs almost nothing) and the converged seed nearest the start wins.

A hole that no seed reaches returns `IKResult.reached == False` with how far the best attempt
stays from the collar and the toe — never a silent best effort.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from boomd.kinematics import frames, jacobian_from_frames
from boomd.model import BoomModel
from boomd.task import CONTROL_HZ

TOL_MM = 0.01          # what "reaches the hole" means: collar and toe both within this
SOLVE_TOL_MM = 1e-4    # what the solver aims for, well inside TOL_MM
MAX_ITER = 40
MAX_STEP_STEPS = 150.0 # trust region: at most this many steps of travel per joint per iteration
DAMPING = 1e-6         # Levenberg–Marquardt damping of J Jᵀ, relative to its mean eigenvalue


@dataclass
class IKResult:
    """The answer for one hole; `q` is the best attempt even when `reached` is False."""

    q: np.ndarray
    reached: bool
    collar_error_mm: float
    toe_error_mm: float
    iterations: int
    seconds: float
    seeds_tried: int
    travel_steps: float = float("nan")  # max_j |q_j − q_start_j| / (a_max_j / f) of the answer
    message: str = ""
    all_q: np.ndarray = field(default=None, repr=False)        # every seed's end posture (K, 8)
    all_reached: np.ndarray = field(default=None, repr=False)  # which of them reach

    def to_dict(self) -> dict:
        return {"reached": self.reached, "collar_error_mm": self.collar_error_mm, "toe_error_mm": self.toe_error_mm,
                "iterations": self.iterations, "seconds": self.seconds, "seeds_tried": self.seeds_tried,
                "travel_steps": self.travel_steps, "message": self.message, "q": [float(x) for x in self.q]}


def step_size(model: BoomModel, control_hz: float = CONTROL_HZ) -> np.ndarray:
    """How far each joint can move in one control step at a_max (rad or mm)."""
    return model.a_max / control_hz


def residuals(model: BoomModel, q, collar_mm, toe_mm):
    """(collar error, toe error) norms in mm for postures q (..., 8)."""
    f = frames(model, np.asarray(q, float))
    tip = f[..., 8, :3, 3]
    length = float(np.linalg.norm(np.asarray(toe_mm) - np.asarray(collar_mm)))
    preview = tip + length * f[..., 8, :3, 2]
    return np.linalg.norm(tip - collar_mm, axis=-1), np.linalg.norm(preview - toe_mm, axis=-1)


def task_error(frames_of_q, collar_mm, toe_mm, length_mm):
    """Task error (K, 6) = (collar − tip, toe − preview point) from FK frames (K, 9, 4, 4); collar, toe
    and length one hole's or one per row ((K, 3), (K,))."""
    tip = frames_of_q[:, 8, :3, 3]
    preview = tip + np.asarray(length_mm, float)[..., None] * frames_of_q[:, 8, :3, 2]
    return np.concatenate([collar_mm - tip, toe_mm - preview], -1)


def error_and_jacobian(model: BoomModel, q, collar_mm, toe_mm, length_mm, frames_of_q=None):
    """Task error (K, 6) and the Jacobian (K, 6, 8) of (tip, preview point) w.r.t. q, from one FK
    pass (`frames_of_q`, when the caller ran it)."""
    f = frames(model, q) if frames_of_q is None else frames_of_q
    err = task_error(f, collar_mm, toe_mm, length_mm)
    return err, jacobian_from_frames(model, f, np.broadcast_to(np.asarray(length_mm, float), q.shape[:1]))


def _damped_solve(jw, rhs):
    """x = Jwᵀ (Jw Jwᵀ + λ I)⁻¹ rhs for rhs (K, 6, m), batched; λ scales with J so units never matter."""
    jjt = jw @ jw.swapaxes(-1, -2)
    reg = DAMPING * np.trace(jjt, axis1=-2, axis2=-1)[:, None, None] / 6.0 + 1e-12
    return jw.swapaxes(-1, -2) @ np.linalg.solve(jjt + reg * np.eye(6), rhs)


def solve_batch(model: BoomModel, collar_mm, toe_mm, seeds, lower=None, upper=None, tol_mm: float = SOLVE_TOL_MM,
                max_iter: int = MAX_ITER, control_hz: float = CONTROL_HZ):
    """Run bounded damped least squares from every seed (K, 8) at once.

    Each iteration takes the minimal-norm step (in steps of travel) that the linearised task
    asks for, so from the start posture the iterate stays near it: measured on the default
    plan, walking on along the solution set to the exact nearest posture shortens the move by
    under 1 %, not worth its iterations. `lower`/`upper` default to the joint ranges (the
    bound solver tightens them). Returns (q (K, 8), collar error (K,), toe error (K,), iterations).
    """
    collar = np.asarray(collar_mm, float)
    toe = np.asarray(toe_mm, float)
    length = float(np.linalg.norm(toe - collar))
    q = np.array(seeds, float, ndmin=2)
    lo = np.broadcast_to(model.q_min if lower is None else lower, q.shape)
    hi = np.broadcast_to(model.q_max if upper is None else upper, q.shape)
    s = step_size(model, control_hz)
    q = np.clip(q, lo, hi)
    active = np.ones(len(q), bool)
    err_c = np.full(len(q), np.inf)
    err_p = np.full(len(q), np.inf)
    it = 0
    for it in range(1, max_iter + 1):
        idx = np.flatnonzero(active)
        qa, lo_a, hi_a = q[idx], lo[idx], hi[idx]
        err, jac = error_and_jacobian(model, qa, collar, toe, length)
        ec = np.linalg.norm(err[:, :3], axis=1)
        ep = np.linalg.norm(err[:, 3:], axis=1)
        err_c[idx], err_p[idx] = ec, ep
        done = (ec <= tol_mm) & (ep <= tol_mm)
        active[idx[done]] = False
        if done.all():
            break
        keep = ~done
        idx, qa, lo_a, hi_a, err, jac = idx[keep], qa[keep], lo_a[keep], hi_a[keep], err[keep], jac[keep]
        jw = jac * s  # columns per step of travel
        free = np.ones_like(qa, bool)
        for _ in range(4):  # active set: a joint at a bound the step pushes out is frozen
            du = _damped_solve(jw * free[:, None, :], err[..., None])[..., 0]
            push_out = free & (((qa <= lo_a + 1e-12) & (du < 0)) | ((qa >= hi_a - 1e-12) & (du > 0)))
            if not push_out.any():
                break
            free &= ~push_out
        peak = np.max(np.abs(du), axis=1, keepdims=True)
        du *= np.minimum(1.0, MAX_STEP_STEPS / np.maximum(peak, 1e-300))
        q[idx] = np.clip(qa + du * s, lo_a, hi_a)
    if active.any():  # errors of the last update
        idx = np.flatnonzero(active)
        err_c[idx], err_p[idx] = residuals(model, q[idx], collar, toe)
    return q, err_c, err_p, it


def default_seeds(model: BoomModel, q_start, n_random: int = 5, seed: int = 0) -> np.ndarray:
    """The start posture, home, a few fixed postures spread over the workspace and random ones."""
    rng = np.random.default_rng(seed)
    mid = 0.5 * (model.q_min + model.q_max)
    half = 0.5 * (model.q_max - model.q_min)
    rows = [np.asarray(q_start, float), model.home, np.clip(mid, model.q_min, model.q_max)]
    rows += list(mid + half * rng.uniform(-0.6, 0.6, (n_random, model.n_joints)))
    return np.array(rows)


def solve(model: BoomModel, collar_mm, toe_mm, q_start=None, seeds=None, tol_mm: float = TOL_MM,
          control_hz: float = CONTROL_HZ, max_iter: int = MAX_ITER) -> IKResult:
    """The reaching posture nearest q_start (in steps of travel), or a result saying how far it stays.

    First from q_start alone (the usual case converges in a few iterations); if that fails,
    from a batch of restarts.
    """
    t0 = time.perf_counter()
    q_start = model.home if q_start is None else model.clip(np.asarray(q_start, float))
    s = step_size(model, control_hz)
    batches = [np.asarray(q_start, float)[None]] if seeds is None else [np.asarray(seeds, float)]
    if seeds is None:
        batches.append(default_seeds(model, q_start)[1:])
    tried = 0
    iterations = 0
    all_q, all_c, all_p = [], [], []
    for batch in batches:
        q, ec, ep, it = solve_batch(model, collar_mm, toe_mm, batch, max_iter=max_iter, control_hz=control_hz)
        tried += len(batch)
        iterations += it
        all_q.append(q), all_c.append(ec), all_p.append(ep)
        if np.any((ec <= tol_mm) & (ep <= tol_mm)):
            break
    q, ec, ep = np.concatenate(all_q), np.concatenate(all_c), np.concatenate(all_p)
    ok = (ec <= tol_mm) & (ep <= tol_mm)
    travel = np.max(np.abs(q - q_start) / s, axis=1)
    if ok.any():
        dist = np.linalg.norm((q - q_start) / s, axis=1)
        best = int(np.flatnonzero(ok)[np.argmin(dist[ok])])
        message = ""
    else:
        best = int(np.argmin(np.maximum(ec, ep)))
        message = (f"unreachable: the best of {tried} IK starts stays {ec[best]:.1f} mm from the collar and "
                   f"{ep[best]:.1f} mm from the toe (tolerance {tol_mm:g} mm) inside the joint ranges")
    return IKResult(q[best].copy(), bool(ok.any()), float(ec[best]), float(ep[best]), iterations,
                    time.perf_counter() - t0, tried, float(travel[best]), message, q, ok)


def solve_hole(model: BoomModel, hole, q_start=None, **kwargs) -> IKResult:
    """`solve` for a plan's Hole (anything with collar_mm and toe_mm)."""
    return solve(model, hole.collar_mm, hole.toe_mm, q_start, **kwargs)


def reach_reason(model: BoomModel, hole) -> str | None:
    """The exact reach check for plans: None if some posture reaches the hole, else why not."""
    result = solve_hole(model, hole)
    return None if result.reached else result.message.removeprefix("unreachable: ")
