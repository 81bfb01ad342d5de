"""The time-optimal bound: the least number of control steps any controller could need for a hole.

Every joint moves at most a_max_j / f per step, so a posture q is reachable from q_start in
T(q) = max_j |q_j − q_start_j| / (a_max_j / f) steps at best; the bound is the min of T over the
postures that put the bit on the hole. Whether T steps suffice is a box-constrained IK problem
(joint ranges intersected with the box q_start ± T·a_max/f), so the bound is found by bisection
on the whole number of steps, each test a batched bounded-DLS solve (`boomd.ik.solve_batch`)
seeded from the best postures found so far, pulled into the box.

The problem is non-convex and local solves overestimate it easily (a single min-max solve from
an arbitrary IK answer is beaten by good controllers), so the candidates are: the minimal-norm
IK posture from the start, IK answers from spread seeds, and any known reaching posture the
caller has (a controller's final or aligned posture). The best feasible one wins.

`tol_mm` says what "on the hole" means. The default (boomd.ik.TOL_MM) is exact reach. The
evaluator passes its alignment tolerance, so that `time_optimal_steps` is the least steps after
which both errors *can* be within it — the same criterion as steps_to_align, which makes the
bound a true lower bound of it (a posture within 10 mm of the hole can be a few steps closer
than one exactly on it when the extension joints are the slow ones).

`method="slsqp"` is an independent second solver (scipy, imported lazily: the machine's
runtime has no scipy) used to cross-check the bisection.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from boomd import ik
from boomd.model import BoomModel
from boomd.task import CONTROL_HZ

BOX_ITER = 15  # DLS iterations per feasibility test (a feasible box converges in a few)


@dataclass
class BoundResult:
    steps: int             # the bound: least whole number of steps
    steps_real: float      # max_j |q_j − q_start_j| / (a_max_j / f) of the posture found
    q: np.ndarray          # a posture that achieves it (within tol_mm of the hole)
    collar_error_mm: float
    toe_error_mm: float
    limiting_joints: tuple[int, ...]  # 1-based joints that move the full `steps_real`
    tol_mm: float
    method: str
    seconds: float

    def to_dict(self) -> dict:
        return {"steps": self.steps, "steps_real": self.steps_real, "collar_error_mm": self.collar_error_mm,
                "toe_error_mm": self.toe_error_mm, "limiting_joints": list(self.limiting_joints),
                "tol_mm": self.tol_mm, "method": self.method, "seconds": self.seconds,
                "q": [float(x) for x in self.q]}


class UnreachableHole(ValueError):
    """No posture found reaches the hole; the message says how far the best attempt stays."""


def travel_steps(model: BoomModel, q, q_start, control_hz: float = CONTROL_HZ):
    """max_j |q_j − q_start_j| / (a_max_j / f) for postures q (..., 8)."""
    return np.max(np.abs(np.asarray(q, float) - q_start) / ik.step_size(model, control_hz), axis=-1)


def _whole_steps(t: float) -> int:
    return int(math.ceil(t - 1e-6))


def _candidates(model, collar, toe, q_start, known, tol_mm, control_hz):
    """Reaching postures to start from: IK from the start and from spread seeds, known postures."""
    seeds = ik.default_seeds(model, q_start, n_random=3)
    if known is not None and len(known):
        seeds = np.concatenate([np.asarray(known, float).reshape(-1, model.n_joints), seeds])
    q, ec, ep, _ = ik.solve_batch(model, collar, toe, seeds, tol_mm=min(tol_mm, ik.SOLVE_TOL_MM),
                                  control_hz=control_hz)
    ok = (ec <= tol_mm) & (ep <= tol_mm)
    if known is not None and len(known):  # a known posture counts as it is, too (it may be within tol already)
        kq = model.clip(np.asarray(known, float).reshape(-1, model.n_joints))
        kc, kp = ik.residuals(model, kq, collar, toe)
        kok = (kc <= tol_mm) & (kp <= tol_mm)
        q, ok = np.concatenate([kq[kok], q]), np.concatenate([kok[kok], ok])
        ec, ep = np.concatenate([kc[kok], ec]), np.concatenate([kp[kok], ep])
    return q, ok, ec, ep


def time_optimal(model: BoomModel, collar_mm, toe_mm, q_start=None, known=None, tol_mm: float = ik.TOL_MM,
                 control_hz: float = CONTROL_HZ, method: str = "bisection", max_candidates: int = 4) -> BoundResult:
    """The time-optimal bound for one hole from q_start; raises UnreachableHole if nothing reaches it."""
    t0 = time.perf_counter()
    collar = np.asarray(collar_mm, float)
    toe = np.asarray(toe_mm, float)
    q_start = model.home if q_start is None else model.clip(np.asarray(q_start, float))
    s = ik.step_size(model, control_hz)
    q, ok, ec, ep = _candidates(model, collar, toe, q_start, known, tol_mm, control_hz)
    if not ok.any():
        best = int(np.argmin(np.maximum(ec, ep)))
        raise UnreachableHole(f"no posture reaches the hole: the best attempt stays {ec[best]:.1f} mm from the collar "
                              f"and {ep[best]:.1f} mm from the toe (tolerance {tol_mm:g} mm)")
    q = q[ok]
    order = np.argsort(travel_steps(model, q, q_start, control_hz))
    cands = q[order[:max_candidates]]
    if method == "bisection":
        best_q = _bisect(model, collar, toe, q_start, cands, tol_mm, control_hz)
    elif method == "slsqp":
        best_q = _slsqp(model, collar, toe, q_start, cands, tol_mm, control_hz)
    else:
        raise ValueError(f"unknown bound method {method!r}; choose bisection or slsqp")
    t_real = float(travel_steps(model, best_q, q_start, control_hz))
    c_err, p_err = (float(x) for x in ik.residuals(model, best_q, collar, toe))
    moved = np.abs(best_q - q_start) / s
    limiting = tuple(int(j) + 1 for j in np.flatnonzero(moved >= t_real * (1 - 1e-3) - 1e-9))
    return BoundResult(_whole_steps(t_real), t_real, best_q, c_err, p_err, limiting, tol_mm, method,
                       time.perf_counter() - t0)


def time_optimal_hole(model: BoomModel, hole, q_start=None, **kwargs) -> BoundResult:
    return time_optimal(model, hole.collar_mm, hole.toe_mm, q_start, **kwargs)


def _bisect(model, collar, toe, q_start, cands, tol_mm, control_hz):
    """Bisection on whole steps n: is there a posture within the n-step box that reaches the hole?"""
    s = ik.step_size(model, control_hz)
    pool = cands.copy()  # the best reaching posture found from each candidate
    best = pool[np.argmin(travel_steps(model, pool, q_start, control_hz))]
    hi = _whole_steps(float(travel_steps(model, best, q_start, control_hz)))  # feasible
    lo = 0  # not known feasible (n = 0 only if the start reaches it, which the candidates would show)
    if hi == 0:
        return best
    first = True
    while hi - lo > 1:
        # The bound is seldom far below the best candidate: probe 80 % of it first, then bisect.
        n = max(lo + 1, int(0.8 * hi)) if first else (lo + hi) // 2
        first = False
        lower = np.maximum(model.q_min, q_start - n * s)
        upper = np.minimum(model.q_max, q_start + n * s)
        # Pull every candidate into the box two ways: clipped, and shrunk radially toward the start.
        scale = n / np.maximum(travel_steps(model, pool, q_start, control_hz), 1e-9)
        seeds = np.concatenate([np.clip(pool, lower, upper),
                                np.clip(q_start + (pool - q_start) * np.minimum(scale, 1.0)[:, None], lower, upper)])
        q, ec, ep, _ = ik.solve_batch(model, collar, toe, seeds, lower, upper, tol_mm=min(tol_mm, ik.SOLVE_TOL_MM),
                                      max_iter=BOX_ITER, control_hz=control_hz)
        ok = (ec <= tol_mm) & (ep <= tol_mm)
        if ok.any():
            k = len(pool)
            for i in np.flatnonzero(ok):  # update each candidate's posture with its own success
                pool[i % k] = q[i]
            best = q[np.flatnonzero(ok)[np.argmin(travel_steps(model, q[ok], q_start, control_hz))]]
            hi = _whole_steps(float(travel_steps(model, best, q_start, control_hz)))
        else:
            lo = n
    return best


def _slsqp(model, collar, toe, q_start, cands, tol_mm, control_hz):
    """min t over (u, t), u = (q − q_start)/(a_max/f): |u_j| ≤ t, q in range, pose on the hole (scipy)."""
    try:
        from scipy.optimize import minimize
    except ImportError as exc:  # the machine's runtime has no scipy
        raise RuntimeError("method 'slsqp' needs scipy (the dev extra); use method 'bisection'") from exc
    s = ik.step_size(model, control_hz)
    length = float(np.linalg.norm(toe - collar))
    d = (toe - collar) / length
    basis = np.linalg.svd(d[None])[2][1:]  # two unit vectors orthogonal to the hole axis

    def pose_residual(x):
        q = q_start + x[:-1] * s
        err, jac = ik.error_and_jacobian(model, q[None], collar, toe, length)
        # collar (3) and the toe's offset across the axis (2): five independent equations, in mm
        res = np.concatenate([err[0, :3], basis @ err[0, 3:]])
        dres = np.concatenate([-jac[0, :3], -basis @ jac[0, 3:]]) * s
        return res, np.hstack([dres, np.zeros((5, 1))])

    n = model.n_joints
    eye = np.eye(n)
    ineq_jac = np.vstack([np.hstack([-eye, np.ones((n, 1))]), np.hstack([eye, np.ones((n, 1))])])
    cons = [
        {"type": "eq", "fun": lambda x: pose_residual(x)[0], "jac": lambda x: pose_residual(x)[1]},
        {"type": "ineq", "fun": lambda x: np.concatenate([x[-1] - x[:-1], x[-1] + x[:-1]]), "jac": lambda x: ineq_jac},
    ]
    bounds = [((lo - q0) / sj, (hi - q0) / sj) for lo, hi, q0, sj in zip(model.q_min, model.q_max, q_start, s)]
    bounds.append((0.0, None))
    best, best_t = None, np.inf
    for cand in cands:
        u0 = (cand - q_start) / s
        x0 = np.append(u0, np.max(np.abs(u0)))
        res = minimize(lambda x: x[-1], x0, jac=lambda x: np.append(np.zeros(n), 1.0), method="SLSQP",
                       bounds=bounds, constraints=cons, options={"maxiter": 200, "ftol": 1e-9})
        q = model.clip(q_start + res.x[:-1] * s)
        # polish onto the hole (SLSQP meets the equalities only to its tolerance), then keep if it reaches
        q = ik.solve_batch(model, collar, toe, q[None], control_hz=control_hz)[0][0]
        c_err, p_err = ik.residuals(model, q, collar, toe)
        t = float(travel_steps(model, q, q_start, control_hz))
        if c_err <= max(tol_mm, ik.TOL_MM) and p_err <= max(tol_mm, ik.TOL_MM) and t < best_t:
            best, best_t = q, t
    if best is None:
        best = cands[0]
    return best


# --- a per-process cache, so several controllers evaluated on one plan share the work -----

_CACHE: dict[tuple, BoundResult] = {}
_CACHE_MAX = 4096


def cached_time_optimal(model: BoomModel, hole, q_start, known=None, tol_mm: float = ik.TOL_MM,
                        control_hz: float = CONTROL_HZ) -> BoundResult:
    """`time_optimal_hole`, remembered per (model, hole, start, tolerance).

    A known posture (a controller's) that already beats the remembered bound by half a step or
    more triggers a new solve seeded with it, so the answer only ever improves.
    """
    q_start = model.home if q_start is None else model.clip(np.asarray(q_start, float))
    key = (model.geometry_fingerprint, np.asarray(hole.collar_mm, float).tobytes(), np.asarray(hole.toe_mm, float).tobytes(),
           q_start.tobytes(), float(tol_mm), float(control_hz))
    hit = _CACHE.get(key)
    if hit is not None:
        if known is None or not len(known):
            return hit
        kq = model.clip(np.asarray(known, float).reshape(-1, model.n_joints))
        kc, kp = ik.residuals(model, kq, hole.collar_mm, hole.toe_mm)
        t = travel_steps(model, kq, q_start, control_hz)
        better = (kc <= tol_mm) & (kp <= tol_mm) & (t < hit.steps_real - 0.5)
        if not better.any():
            return hit
        known = np.concatenate([kq, hit.q[None]])
    result = time_optimal(model, hole.collar_mm, hole.toe_mm, q_start, known=known, tol_mm=tol_mm,
                          control_hz=control_hz)
    if hit is not None and hit.steps_real < result.steps_real:
        result = hit
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = result
    return result
