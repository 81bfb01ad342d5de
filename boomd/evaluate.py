"""The evaluator: runs a controller on every hole of a plan and reports the SPEC §3 metrics."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from boomd.config import packaged_precision_mm
from boomd.errors import BoomdError
from boomd.bound import UnreachableHole, cached_time_optimal
from boomd.controllers import Controller
from boomd.kinematics import forward
from boomd.model import BoomModel
from boomd.plans import Plan
from boomd.progress import Progress
from boomd.task import ALIGN_TOL_MM, HORIZON, KinematicBoom, episode_metrics, hole_errors

STARTS = ("home", "sequential")
BACKENDS = ("kinematic", "limited", "guarded", "mujoco")


class LimitedKinematicBoom(KinematicBoom):
    """The kinematic transition behind the packaged daemon config's limit layer (`boomd.limits.bound`:
    rate, slew, braking short of the range margins), without valves or keep-out: a policy whose
    approach needs a joint inside a braking margin shows it here, where the plain transition lets a
    joint sit at its very end. `applied` is what the limit layer let through, the metrics' rates."""

    def __init__(self, model: BoomModel, settings=()):
        from boomd.limits import packaged_output_stage

        super().__init__(model)
        self.limits, _ = packaged_output_stage(model, self.dt, settings)
        self.applied = np.zeros(model.n_joints)

    def reset(self, q) -> np.ndarray:
        self.applied = np.zeros(self.model.n_joints)  # a seek starts from rest
        return super().reset(q)

    def step(self, rates) -> np.ndarray:
        from boomd.limits import bound

        self.applied = bound(self.limits, np.asarray(rates, float), self.q, self.applied, self.applied)[2]
        return super().step(self.applied)


class GuardedKinematicBoom(LimitedKinematicBoom):
    """`limited` plus the daemon's face keep-out (its `output.keep_out` and `keep_out_until_mm`), on the
    daemon's own valve-flow estimate of the rates sent: the kinematic model with the keep-out on, so a
    policy's approach to the face is judged with the guard as well as without it. No valves, so no
    deadband compensation (`limited`'s other output-stage difference from the daemon)."""

    SECTIONS = ("limits", "actuator", "output")
    OUTPUT_KEYS = ("keep_out", "keep_out_until_mm")  # of `output:`, the keep-out's (no valves: no compensation)

    def __init__(self, model: BoomModel, settings=()):
        from boomd.config import load_config, with_settings
        from boomd.limits import nominal_valves

        super().__init__(model, settings)
        config = load_config(None)
        self.output = (with_settings(config, list(settings)) if settings else config).output
        self.valves = nominal_valves(self.limits, model.n_joints)
        self.flow = np.zeros(model.n_joints)
        self.hole, self.start_tip_x_mm = None, -np.inf

    def reset(self, q) -> np.ndarray:
        self.flow, self.hole = np.zeros(self.model.n_joints), None  # seek(hole) names the next one
        return super().reset(q)

    def seek(self, hole) -> None:
        """The hole about to be sought from the current posture (its face plane, as the daemon's)."""
        self.hole, self.start_tip_x_mm = hole, float(forward(self.model, self.q).tip_mm[0])

    def step(self, rates) -> np.ndarray:
        from boomd.limits import enforce, face_keep_out, valve_flow_after

        if self.hole is None:
            raise BoomdError("the guarded backend guards a seek's face: call seek(hole) after reset (boomd.evaluate.run_hole does)")
        pose = forward(self.model, self.q)
        keep_out = face_keep_out(self.limits, self.output, self.model, self.hole.collar_mm[0], pose,
                                 float(np.linalg.norm(pose.tip_mm - self.hole.collar_mm)), self.start_tip_x_mm, self.flow, self.applied)
        sent = enforce(self.limits, np.asarray(rates, float), self.q, self.applied, self.applied, keep_out=keep_out).rates
        self.flow = valve_flow_after(self.limits, self.valves, sent, self.applied, self.flow)
        self.applied = sent
        return KinematicBoom.step(self, sent)


def make_backend(name: str, model: BoomModel, settings=()):
    """`settings`: daemon config changes for the `limited` backend's limit layer (`boomd eval --set`)."""
    if settings and name not in ("limited", "guarded"):
        raise BoomdError(f"--set changes the daemon config's limit layer, which only the limited and guarded backends run (not {name})")
    from boomd.limits import LimitParams

    sections = GuardedKinematicBoom.SECTIONS if name == "guarded" else LimitParams.CONFIG_SECTIONS
    ignored = [s for s in settings if s.partition(".")[0] not in sections
               or (name == "guarded" and s.partition(".")[0] == "output"
                   and s.partition("=")[0].partition(".")[2] not in GuardedKinematicBoom.OUTPUT_KEYS)]
    if ignored:
        built = " and ".join(sections) + (f" (of output: {', '.join(GuardedKinematicBoom.OUTPUT_KEYS)})" if name == "guarded" else "")
        raise BoomdError(f"--set {ignored[0]}: the {name} backend runs the limit layer{' and keep-out' if name == 'guarded' else ' alone'}, "
                         f"built from {built}; this setting would have no effect there")
    if name == "kinematic":
        return KinematicBoom(model)
    if name == "limited":
        return LimitedKinematicBoom(model, settings)
    if name == "guarded":
        return GuardedKinematicBoom(model, settings)
    if name == "mujoco":
        from sim_bridge.mujoco_boom import MujocoBoom  # the simulator is an optional extra

        return MujocoBoom(model)
    raise ValueError(f"unknown backend {name!r}; choose from {', '.join(BACKENDS)}")


@dataclass
class HoleResult:
    id: str
    kind: str | None
    current_mm: float
    preview_mm: float
    steps_to_align: int | None
    moving_steps_integrated: int
    moving_steps_hierarchical: int
    final_q: np.ndarray = field(repr=False)
    start_q: np.ndarray = field(repr=False)
    # The least steps any controller could need (boomd.bound, at the same tolerance); None if not computed.
    time_optimal_steps: int | None = None
    steps_to_precision: int | None = None  # both errors within the daemon's precision tolerances for good
    sign_reversals: list | None = None  # per joint, command sign reversals during the hole
    face_overshoot_mm: float = 0.0  # bit past the face plane before the collar was reached (task.face_overshoot_mm)

    @property
    def aligned(self) -> bool:
        return self.steps_to_align is not None

    def to_dict(self) -> dict:
        return {
            "id": self.id, "kind": self.kind,
            "current_mm": self.current_mm, "preview_mm": self.preview_mm,
            "steps_to_align": self.steps_to_align, "aligned": self.aligned,
            "moving_steps_integrated": self.moving_steps_integrated,
            "moving_steps_hierarchical": self.moving_steps_hierarchical,
            "time_optimal_steps": self.time_optimal_steps,
            "steps_to_precision": self.steps_to_precision, "precise": self.steps_to_precision is not None,
            "sign_reversals": self.sign_reversals, "face_overshoot_mm": self.face_overshoot_mm,
            "start_q": [float(x) for x in self.start_q], "final_q": [float(x) for x in self.final_q],
        }


def run_hole(model: BoomModel, controller: Controller, backend, hole, q_start, max_steps: int = HORIZON,
             tol_mm: float = ALIGN_TOL_MM) -> tuple[HoleResult, float, dict]:
    """One episode; returns its result, the controller's total decision time (s) and the trace."""
    q = backend.reset(q_start)
    if hasattr(backend, "seek"):  # a backend that guards the face needs the hole's plane
        backend.seek(hole)
    controller.reset(q, hole)
    current = np.empty(max_steps)
    preview = np.empty(max_steps)
    rates = np.empty((max_steps, model.n_joints))
    qs = np.empty((max_steps + 1, model.n_joints))
    qs[0] = q
    tip_x = np.empty(max_steps)
    decision_s = 0.0
    for t in range(max_steps):
        t0 = time.perf_counter()
        request = controller.command(q, hole, previous=rates[t - 1] if t else np.zeros(model.n_joints))
        decision_s += time.perf_counter() - t0
        # The action space of the task: finite rates within ±a_max.
        applied = np.clip(np.nan_to_num(np.asarray(request, float)), -model.a_max, model.a_max)
        q = backend.step(applied)
        applied = getattr(backend, "applied", applied)  # behind a limit layer: what it let through
        pose = forward(model, q)
        err = hole_errors(pose, hole.collar_mm, hole.toe_mm)
        current[t], preview[t], tip_x[t] = err.current_norm_mm, err.preview_norm_mm, pose.tip_mm[0]
        rates[t] = applied
        qs[t + 1] = q
    m = episode_metrics(current, preview, rates, model.a_max, tol_mm, precision_mm=packaged_precision_mm(),
                        tip_x_mm=tip_x, collar_x_mm=float(hole.collar_mm[0]),
                        start_tip_x_mm=float(forward(model, qs[0]).tip_mm[0]))
    result = result_from_metrics(hole, m, q, q_start)
    return result, decision_s, {"q": qs, "rates": rates, "current_mm": current, "preview_mm": preview}


def result_from_metrics(hole, m, final_q, start_q) -> HoleResult:
    return HoleResult(hole.id, hole.kind, m.current_mm, m.preview_mm, m.steps_to_align, m.moving_steps_integrated,
                      m.moving_steps_hierarchical, np.array(final_q, float), np.array(start_q, float),
                      steps_to_precision=m.steps_to_precision,
                      sign_reversals=[int(x) for x in m.sign_reversals_per_joint],
                      face_overshoot_mm=m.face_overshoot_mm)


def evaluate(model: BoomModel, plan: Plan, controller: Controller, start: str = "home", backend: str = "kinematic",
             max_steps: int = HORIZON, tol_mm: float = ALIGN_TOL_MM, progress: bool = True, bound: bool = True,
             settings=()) -> dict:
    """Run every hole; with `bound`, also each hole's time-optimal bound (seeded with the controller's postures)."""
    if start not in STARTS:
        raise ValueError(f"unknown start {start!r}; choose from {', '.join(STARTS)}")
    sim = make_backend(backend, model, settings)
    results: list[HoleResult] = []
    decision_s = 0.0
    bar = Progress(len(plan), f"eval {controller.name}", enabled=progress)
    q_start = model.home
    for hole in plan.holes:
        result, seconds, trace = run_hole(model, controller, sim, hole, q_start, max_steps, tol_mm)
        if bound:
            result.time_optimal_steps = hole_bound(model, hole, result, trace, tol_mm)
        results.append(result)
        decision_s += seconds
        if start == "sequential":
            q_start = result.final_q
        bar.update(1, f"{hole.id}: {result.current_mm:.2f}/{result.preview_mm:.2f} mm")
    bar.close()
    out = report(results, decision_s / (len(plan) * max_steps) * 1e3, plan, controller, start, backend, max_steps, tol_mm)
    if settings:
        out["settings"] = list(settings)
    return out


def hole_bound(model: BoomModel, hole, result: HoleResult, trace: dict, tol_mm: float) -> int | None:
    """The hole's time-optimal steps from the episode's start; the controller's aligned and final
    postures seed the solve (a known reaching posture keeps it from overestimating). None if no
    posture reaches the hole."""
    known = [result.final_q]
    if result.steps_to_align is not None:
        known.append(trace["q"][result.steps_to_align])
    try:
        return cached_time_optimal(model, hole, result.start_q, np.array(known), tol_mm).steps
    except UnreachableHole:
        return None


def summarize(results: list[HoleResult], decision_ms_per_step: float) -> dict:
    current = np.array([r.current_mm for r in results])
    preview = np.array([r.preview_mm for r in results])
    aligned = [r.steps_to_align for r in results if r.aligned]
    precise = [r.steps_to_precision for r in results if r.steps_to_precision is not None]
    ratios = [r.steps_to_align / r.time_optimal_steps for r in results if r.aligned and r.time_optimal_steps]
    return {
        "holes": len(results),
        "eps_current_mm": float(current.mean()),
        "eps_current_mm_std": float(current.std()),
        "eps_preview_mm": float(preview.mean()),
        "eps_preview_mm_std": float(preview.std()),
        "eps_current_mm_max": float(current.max()),
        "eps_preview_mm_max": float(preview.max()),
        "steps_to_align_mean": float(np.mean(aligned)) if aligned else None,
        "aligned_fraction": len(aligned) / len(results),
        "moving_steps_integrated_mean": float(np.mean([r.moving_steps_integrated for r in results])),
        "moving_steps_hierarchical_mean": float(np.mean([r.moving_steps_hierarchical for r in results])),
        "decision_ms_per_step": decision_ms_per_step,
        # mean of steps_to_align / time_optimal_steps over aligned holes (None without the bound)
        "steps_ratio_to_bound_mean": float(np.mean(ratios)) if ratios else None,
        "precise_fraction": len(precise) / len(results),
        "steps_to_precision_mean": float(np.mean(precise)) if precise else None,
        "face_overshoot_mm_max": float(max(r.face_overshoot_mm for r in results)),
        "sign_reversals_per_joint_mean": (np.mean([r.sign_reversals for r in results], axis=0).round(2).tolist()
                                          if all(r.sign_reversals is not None for r in results) else None),
    }


def report(results, decision_ms_per_step, plan, controller, start, backend, max_steps, tol_mm) -> dict:
    return {
        "plan": plan.name,
        "controller": controller.describe(),
        "start": start,
        "backend": backend,
        "max_steps": max_steps,
        "tol_mm": tol_mm,
        "summary": summarize(results, decision_ms_per_step),
        "holes": [r.to_dict() for r in results],
    }


def format_table(result: dict) -> str:
    lines = [f"{'hole':<8}{'kind':<9}{'collar mm':>11}{'toe mm':>10}{'align':>7}{'integ':>7}{'hier':>7}{'bound':>7}"]
    for h in result["holes"]:
        align = "-" if h["steps_to_align"] is None else str(h["steps_to_align"])
        lines.append(f"{h['id']:<8}{(h['kind'] or ''):<9}{h['current_mm']:>11.3f}{h['preview_mm']:>10.3f}{align:>7}"
                     f"{h['moving_steps_integrated']:>7}{h['moving_steps_hierarchical']:>7}"
                     f"{'-' if h.get('time_optimal_steps') is None else h['time_optimal_steps']:>7}")
    s = result["summary"]
    align = "never" if s["steps_to_align_mean"] is None else f"{s['steps_to_align_mean']:.1f}"
    lines += [
        "",
        f"controller {result['controller']['name']}, plan {result['plan']}, start {result['start']}, backend {result['backend']}",
        f"holes {s['holes']}   eps_current {s['eps_current_mm']:.3f} ± {s['eps_current_mm_std']:.3f} mm   "
        f"eps_preview {s['eps_preview_mm']:.3f} ± {s['eps_preview_mm_std']:.3f} mm",
        f"aligned {100 * s['aligned_fraction']:.1f} % (≤ {result['tol_mm']:g} mm)   steps to align {align}   "
        f"moving steps integrated {s['moving_steps_integrated_mean']:.1f} / hierarchical {s['moving_steps_hierarchical_mean']:.1f}   "
        f"decision {s['decision_ms_per_step']:.4f} ms/step",
    ]
    if s.get("steps_ratio_to_bound_mean") is not None:
        lines.append(f"steps to align / time-optimal bound: {s['steps_ratio_to_bound_mean']:.3f} (mean over aligned holes)")
    return "\n".join(lines)
