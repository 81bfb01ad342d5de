"""Hardware-in-the-loop results: per-hole metrics of a bridge + daemon run, its table and figure.

The errors are the true ones, from the simulated boom's posture (MuJoCo), not what the daemon
believed; the metrics are boomd.task's (`episode_metrics`) and the summary boomd.evaluate's
(`summarize`), so a HIL run and `boomd eval` report the same keys, computed the same way.
"""

from __future__ import annotations

import numpy as np

from boomd.config import packaged_precision_mm
from boomd.evaluate import HoleResult, hole_bound, result_from_metrics, summarize
from boomd.kinematics import forward
from boomd.model import BoomModel
from boomd.plans import Plan
from boomd.task import episode_metrics, hole_errors


def _trace(model: BoomModel, cycles, hole):
    q = np.array([c.q for c in cycles])
    rates = np.array([c.rates for c in cycles])
    pose = forward(model, q)
    err = hole_errors(pose, hole.collar_mm, hole.toe_mm)
    return q, rates, err.current_norm_mm, err.preview_norm_mm, pose.tip_mm[:, 0]


def hole_results(model: BoomModel, plan: Plan, visits, cycles, tol_mm: float,
                 bound: bool = True, precision_mm: tuple[float, float] | None = None) -> tuple[list[HoleResult], list[dict]]:
    """One HoleResult per visited hole (the cycles between its seek and the panel moving on),
    and the per-hole extras the demo prints (daemon steps, seconds, faults)."""
    results, extras = [], []
    times = np.array([c.t for c in cycles]) if cycles else np.zeros(0)
    for visit in visits:
        hole = plan.holes[visit.index]
        end = visit.end_s if visit.end_s is not None else np.inf
        pick = [i for i in np.flatnonzero((times >= visit.seek_s) & (times <= end))]
        if not pick:
            continue
        sel = [cycles[i] for i in pick]
        q, rates, current, preview, tip_x = _trace(model, sel, hole)
        m = episode_metrics(current, preview, rates, model.a_max, tol_mm, precision_mm=precision_mm or packaged_precision_mm(),
                            tip_x_mm=tip_x, collar_x_mm=float(hole.collar_mm[0]))
        result = result_from_metrics(hole, m, q[-1], q[0])
        if bound:
            # The time-optimal steps from the hole's start posture, as `boomd eval` reports them
            # (trace["q"][t] must be the posture after t steps: q[t - 1] here).
            result.time_optimal_steps = hole_bound(model, hole, result, {"q": np.vstack([q[:1], q])}, tol_mm)
        results.append(result)
        extras.append({"id": hole.id, "daemon_aligned": visit.aligned, "daemon_steps": visit.steps,
                       "seconds": None if visit.seconds is None else round(visit.seconds, 2),
                       "cycles": len(sel), "faults": list(visit.faults), "resets": visit.resets,
                       "daemon_collar_mm": visit.daemon_collar_mm, "daemon_toe_mm": visit.daemon_toe_mm})
    return results, extras


def report(results, extras, decision_ms_per_step, plan, controller: dict, start: str, tol_mm: float) -> dict:
    """The `boomd eval` JSON layout (plan, controller, start, backend, max_steps, tol_mm, summary,
    holes), backend "hil"; each hole also carries the daemon's view (steps, seconds, faults)."""
    holes = []
    for r, x in zip(results, extras):
        d = r.to_dict()
        d.update({k: val for k, val in x.items() if k != "id"})
        holes.append(d)
    return {
        "plan": plan.name,
        "controller": controller,
        "start": start,
        "backend": "hil",
        "max_steps": max((x["cycles"] for x in extras), default=0),
        "tol_mm": tol_mm,
        "summary": summarize(results, decision_ms_per_step) if results else None,
        "holes": holes,
    }


RATIO_KEYS = ("eps_current_mm", "eps_preview_mm", "aligned_fraction", "steps_to_align_mean",
              "steps_ratio_to_bound_mean", "moving_steps_integrated_mean", "moving_steps_hierarchical_mean")


def ratios(hil_summary: dict, kinematic_summary: dict) -> dict:
    """HIL / kinematic for the headline metrics (None where a side has no value or zero)."""
    out = {}
    for key in RATIO_KEYS:
        a, b = hil_summary.get(key), kinematic_summary.get(key)
        out[key] = None if a is None or not b else a / b
    return out


def format_table(result: dict) -> str:
    lines = [f"{'hole':<8}{'kind':<9}{'collar mm':>11}{'toe mm':>10}{'steps':>7}{'seconds':>9}  daemon"]
    for h in result["holes"]:
        steps = "-" if h["daemon_steps"] is None else str(h["daemon_steps"])
        secs = "-" if h["seconds"] is None else f"{h['seconds']:.1f}"
        note = "aligned" if h["daemon_aligned"] else "NOT aligned"
        if h["faults"]:
            note += "; faults: " + ", ".join(h["faults"])
        lines.append(f"{h['id']:<8}{(h['kind'] or ''):<9}{h['current_mm']:>11.3f}{h['preview_mm']:>10.3f}{steps:>7}{secs:>9}  {note}")
    s = result["summary"]
    if s is None:
        return "\n".join(lines + ["", "no hole was visited"])
    align = "never" if s["steps_to_align_mean"] is None else f"{s['steps_to_align_mean']:.1f}"
    if s.get("steps_ratio_to_bound_mean") is not None:
        align += f" ({s['steps_ratio_to_bound_mean']:.2f}× the time-optimal bound)"
    lines += [
        "",
        f"HIL: controller {result['controller']['name']}, plan {result['plan']}, start {result['start']}",
        f"holes {s['holes']}   eps_current {s['eps_current_mm']:.3f} ± {s['eps_current_mm_std']:.3f} mm   "
        f"eps_preview {s['eps_preview_mm']:.3f} ± {s['eps_preview_mm_std']:.3f} mm   (true errors, from the simulated boom)",
        f"aligned {100 * s['aligned_fraction']:.1f} % (≤ {result['tol_mm']:g} mm)   steps to align {align}   "
        f"moving steps integrated {s['moving_steps_integrated_mean']:.1f} / hierarchical {s['moving_steps_hierarchical_mean']:.1f}",
    ]
    if "kinematic" in result:
        k = result["kinematic"]["summary"]
        r = result["ratio_to_kinematic"]

        def fmt(x):
            return "-" if x is None else f"{x:.4g}"
        lines += ["", f"{'':<32}{'HIL':>12}{'kinematic':>12}{'HIL/kin':>12}"]
        for key in RATIO_KEYS:
            lines.append(f"{key:<32}{fmt(s.get(key)):>12}{fmt(k.get(key)):>12}{fmt(r.get(key)):>12}")
        lines.append("(kinematic: `boomd eval`, every hole runs all its steps; HIL: the daemon stops at ALIGNED)")
    return "\n".join(lines)


def plot(path, model: BoomModel, plan: Plan, visits, cycles, events=()) -> None:
    """Joint trajectories (fraction of each range) and collar/toe errors over simulated time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_q, ax_e) = plt.subplots(2, 1, figsize=(12, 8), sharex=True, constrained_layout=True)
    if cycles:
        t = np.array([c.t for c in cycles])
        q = np.array([c.q for c in cycles])
        frac = (q - model.q_min) / (model.q_max - model.q_min)
        for j, name in enumerate(model.joint_names):
            ax_q.plot(t, frac[:, j], lw=1, label=f"{j + 1} {name}")
        for visit in visits:
            hole = plan.holes[visit.index]
            end = visit.end_s if visit.end_s is not None else t[-1]
            sel = (t >= visit.seek_s) & (t <= end)
            if sel.any():
                _, _, cur, pre, _ = _trace(model, [c for c, s in zip(cycles, sel) if s], hole)
                ax_e.semilogy(t[sel], np.maximum(cur, 1e-2), color="tab:blue", lw=1)
                ax_e.semilogy(t[sel], np.maximum(pre, 1e-2), color="tab:orange", lw=1)
            ax_q.axvline(visit.seek_s, color="0.85", lw=0.5)
            ax_e.axvline(visit.seek_s, color="0.85", lw=0.5)
    for when, text in events:
        if "fault" in text.lower():
            ax_e.axvline(when, color="tab:red", lw=0.8, alpha=0.6)
    ax_e.axhline(10.0, color="0.4", ls="--", lw=0.8)
    ax_q.set_ylabel("joint position (fraction of range)")
    ax_q.legend(ncol=4, fontsize=7, loc="upper right")
    ax_e.set_ylabel("error, mm (log)")
    ax_e.set_xlabel("simulated time, s")
    ax_e.plot([], [], color="tab:blue", label="collar ‖δ_current‖")
    ax_e.plot([], [], color="tab:orange", label="toe ‖δ_preview‖")
    ax_e.plot([], [], color="tab:red", label="fault")
    ax_e.legend(fontsize=8, loc="upper right")
    ax_q.set_title(f"HIL run: {plan.name}, {len(visits)} holes (true posture from the simulated boom)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
