"""`boomd bench baselines`: the paper's Table II for our boom, with the physical limit beside it.

For the default plan and a held-out sample (`sample_plan(HELD_OUT_SEED, HELD_OUT_HOLES)`), every
hole from home:
- the IK alone: worst residual, joint ranges, solve time (median and p95 over holes, each
  hole's best of --repeat solves, one core);
- each classical controller through the evaluator: errors, alignment, steps to align, the
  paper's joint-moving counts (integrated = max over joints, hierarchical = sum), decision time,
  and steps to align as a ratio to the time-optimal bound;
- the bound itself (within the alignment tolerance, and for exact reach), by hole kind.

`--controller SPEC` (repeatable) adds controllers to the table, e.g. learned policies
(`policy:PATH`): the paper's Table II is the learned integrated controller against the
hierarchical one, so a policy's row belongs beside the classical ones, under the same protocol.

Prints markdown; --json writes the same figures as JSON. Exit status 1 if a target is missed
(IK residual > 0.01 mm or outside a range, median solve > 5 ms, a controller beating the bound).
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from boomd import bound as bnd
from boomd import ik, paper
from boomd.controllers import make_controller
from boomd.evaluate import evaluate
from boomd.model import default_model
from boomd.plans import load_plan, sample_plan
from boomd.task import ALIGN_TOL_MM, HORIZON

HELD_OUT_SEED = 7331   # written down so the sample can be drawn again: sample_plan(7331, 100)
HELD_OUT_HOLES = 100
IK_MEDIAN_TARGET_MS = 5.0
# The hierarchical baseline needs the sum of its joints' moves, often past the 600-step horizon.
CONTROLLERS = (("ik-sequential", 2000), ("ik-synchronized", HORIZON), ("resolved-rate", HORIZON))
TAKES_CONTROLLERS = True  # `boomd bench baselines --controller policy:PATH` adds rows


def _ik_figures(model, plan, repeat: int) -> dict:
    times, collar, toe, restarts, in_range = [], [], [], 0, True
    for hole in plan.holes:
        best = np.inf
        for _ in range(max(1, repeat)):
            result = ik.solve_hole(model, hole)
            best = min(best, result.seconds)
        times.append(best * 1e3)
        collar.append(result.collar_error_mm if result.reached else np.inf)
        toe.append(result.toe_error_mm if result.reached else np.inf)
        restarts += result.seeds_tried > 1
        in_range &= bool(np.all(result.q >= model.q_min) and np.all(result.q <= model.q_max))
    return {"holes": len(plan), "collar_error_mm_max": float(max(collar)), "toe_error_mm_max": float(max(toe)),
            "all_within_ranges": in_range, "holes_needing_restarts": restarts,
            "solve_ms_median": float(np.median(times)), "solve_ms_p95": float(np.percentile(times, 95)),
            "solve_ms_max": float(max(times))}


def _plan_figures(model, plan, repeat: int, progress, extra=()) -> dict:
    out = {"plan": plan.name, "holes": len(plan), "ik": _ik_figures(model, plan, repeat), "controllers": {}}
    progress(f"{plan.name}: IK median {out['ik']['solve_ms_median']:.2f} ms")
    runs = {}
    controllers = list(CONTROLLERS) + [(spec, HORIZON) for spec in extra]
    for name, max_steps in controllers:
        t0 = time.perf_counter()
        runs[name] = evaluate(model, plan, make_controller(name, model), max_steps=max_steps, progress=False)
        progress(f"{plan.name}: {name} in {time.perf_counter() - t0:.1f} s")
    # The bound per hole: the best found over all controllers' postures (the cache holds it), and
    # the exact-reach bound seeded with every controller's final posture.
    within, exact, exact_s = [], [], []
    for i, hole in enumerate(plan.holes):
        within.append(bnd.cached_time_optimal(model, hole, model.home, tol_mm=ALIGN_TOL_MM))
        finals = np.array([runs[name]["holes"][i]["final_q"] for name, _ in controllers])
        t0 = time.perf_counter()
        exact.append(bnd.time_optimal_hole(model, hole, model.home, known=finals))
        exact_s.append(time.perf_counter() - t0)
    steps = np.array([b.steps for b in within])
    kinds = [h.kind or "unspecified" for h in plan.holes]
    out["bound"] = {
        "tol_mm": ALIGN_TOL_MM,
        "steps_mean": float(steps.mean()), "steps_max": int(steps.max()),
        "hole_max": plan.holes[int(steps.argmax())].id,
        "exact_steps_mean": float(np.mean([b.steps for b in exact])),
        "exact_solve_ms_median": float(np.median(exact_s) * 1e3),
        "limited_by_prismatic_fraction": float(np.mean([bool({3, 8} & set(b.limiting_joints)) for b in exact])),
        "by_kind": {k: {"holes": kinds.count(k), "steps_mean": float(steps[[x == k for x in kinds]].mean()),
                        "steps_max": int(steps[[x == k for x in kinds]].max())} for k in sorted(set(kinds))},
        "per_hole": [{"id": h.id, "kind": h.kind, "time_optimal_steps": int(b.steps), "exact_steps": int(e.steps),
                      "limiting_joints": list(e.limiting_joints)} for h, b, e in zip(plan.holes, within, exact)],
    }
    for name, _ in controllers:
        holes = runs[name]["holes"]
        s = runs[name]["summary"]
        aligned = [(h["steps_to_align"], b) for h, b in zip(holes, steps) if h["aligned"]]
        ratios = [a / b for a, b in aligned if b > 0]
        beats = sum(1 for a, b in aligned if a < b - 1)
        out["controllers"][name] = {
            "max_steps": runs[name]["max_steps"],
            "eps_current_mm": s["eps_current_mm"], "eps_preview_mm": s["eps_preview_mm"],
            "aligned_fraction": s["aligned_fraction"], "steps_to_align_mean": s["steps_to_align_mean"],
            "moving_steps_integrated_mean": s["moving_steps_integrated_mean"],
            "moving_steps_hierarchical_mean": s["moving_steps_hierarchical_mean"],
            "steps_ratio_to_bound_mean": float(np.mean(ratios)) if ratios else None,
            "holes_beating_bound": beats,
            "decision_ms_per_step": s["decision_ms_per_step"],
            "failures": runs[name]["controller"].get("failure"),
        }
    return out


def _fmt(x, spec=".1f"):
    return "–" if x is None else format(x, spec)


def _markdown(report: dict) -> str:
    lines = [f"# Classical baselines and the time-optimal bound (boom {report['boom_fingerprint']})", "",
             f"Made by `{report['command']}` (this markdown is its stdout); every hole from home, kinematic backend, alignment within "
             f"{ALIGN_TOL_MM:g} mm; held-out sample = `sample_plan({HELD_OUT_SEED}, {HELD_OUT_HOLES})`.", ""]
    lines += ["## IK (bounded damped least squares, batched restarts)", "",
              "| plan | holes | worst collar / toe residual (mm) | in ranges | restarts needed | "
              "solve median (ms) | p95 (ms) | max (ms) |", "|---|---:|---:|:---:|---:|---:|---:|---:|"]
    for p in report["plans"]:
        k = p["ik"]
        lines.append(f"| {p['plan']} | {k['holes']} | {k['collar_error_mm_max']:.1e} / {k['toe_error_mm_max']:.1e} | "
                     f"{'yes' if k['all_within_ranges'] else 'NO'} | {k['holes_needing_restarts']} | "
                     f"{k['solve_ms_median']:.2f} | {k['solve_ms_p95']:.2f} | {k['solve_ms_max']:.2f} |")
    lines += ["", f"Solve time: each hole's best of {report['repeat']} solves (the machine is shared); "
              "the paper quotes 0.4–0.6 s per numerical IK solve.", ""]
    lines += ["## Table II for our boom (steps per hole, means over holes)", "",
              "| plan | controller | ε_current (mm) | ε_preview (mm) | aligned | steps to align | "
              "moving steps integrated | moving steps hierarchical | ÷ bound | beats bound | decision (ms/step) |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for p in report["plans"]:
        for name, c in p["controllers"].items():
            lines.append(f"| {p['plan']} | {name} (horizon {c['max_steps']}) | {c['eps_current_mm']:.4f} | "
                         f"{c['eps_preview_mm']:.4f} | {100 * c['aligned_fraction']:.0f} % | "
                         f"{_fmt(c['steps_to_align_mean'])} | {c['moving_steps_integrated_mean']:.1f} | "
                         f"{c['moving_steps_hierarchical_mean']:.1f} | {_fmt(c['steps_ratio_to_bound_mean'], '.3f')} | "
                         f"{c['holes_beating_bound']} | {c['decision_ms_per_step']:.3f} |")
        b = p["bound"]
        lines.append(f"| {p['plan']} | **time-optimal bound** | | | | {b['steps_mean']:.1f} | | | 1 | | |")
    lines += ["", f"Paper (DSAC vs hierarchical): {paper.TABLE2_STEPS['integrated'][0]} vs "
              f"{paper.TABLE2_STEPS['hierarchical'][0]} steps. \"beats bound\": holes where steps to "
              "align < bound − 1 (must be 0).", ""]
    lines += ["## The bound", "",
              f"| plan | within {ALIGN_TOL_MM:g} mm: mean | max (hole) | exact reach: mean | exact solve median (ms) | "
              "limited by an extension joint | by kind: mean (max) |", "|---|---:|---:|---:|---:|---:|---|"]
    for p in report["plans"]:
        b = p["bound"]
        kinds = ", ".join(f"{k} {v['steps_mean']:.0f} ({v['steps_max']})" for k, v in b["by_kind"].items())
        lines.append(f"| {p['plan']} | {b['steps_mean']:.1f} | {b['steps_max']} ({b['hole_max']}) | "
                     f"{b['exact_steps_mean']:.1f} | {b['exact_solve_ms_median']:.0f} | "
                     f"{100 * b['limited_by_prismatic_fraction']:.0f} % | {kinds} |")
    lines += ["", "Bound = min over reaching postures of max_j |q_j − q_start_j| / (a_max_j / 10 Hz), in whole steps; "
              "'within 10 mm' is the same criterion as steps to align, so no controller can beat it."]
    if report["verdicts"]:
        lines += ["", "**Targets missed:** " + "; ".join(report["verdicts"])]
    else:
        lines += ["", "All targets met: IK residual ≤ 0.01 mm within the joint ranges on every hole, median solve "
                  f"≤ {IK_MEDIAN_TARGET_MS:g} ms, no controller beats the bound."]
    return "\n".join(lines)


def run(args) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    model = default_model()
    plans = [load_plan(None, model), sample_plan(HELD_OUT_SEED, HELD_OUT_HOLES, f"held-out-seed{HELD_OUT_SEED}")]

    def progress(msg):
        print(f"[baselines] {msg}", file=sys.stderr, flush=True)

    extra = list(getattr(args, "controller", None) or [])
    repeated = sorted({c for c in extra if extra.count(c) > 1 or c in dict(CONTROLLERS)})
    if repeated:
        raise SystemExit(f"boomd bench baselines: --controller {repeated[0]} is already a row of the table")
    for spec in extra:  # a bad policy path fails now, not after the IK timing
        make_controller(spec, model)
    command = "boomd bench baselines" + (f" --repeat {args.repeat}" if args.repeat != 5 else "") + \
              "".join(f" --controller {c}" for c in extra) + (f" --json {args.json}" if args.json else "")
    report = {"boom_fingerprint": model.fingerprint, "command": command, "repeat": args.repeat,
              "held_out_seed": HELD_OUT_SEED, "plans": [_plan_figures(model, p, args.repeat, progress, extra) for p in plans]}
    verdicts = []
    for p in report["plans"]:
        k = p["ik"]
        if max(k["collar_error_mm_max"], k["toe_error_mm_max"]) > ik.TOL_MM or not k["all_within_ranges"]:
            verdicts.append(f"{p['plan']}: IK residual or range")
        if k["solve_ms_median"] > IK_MEDIAN_TARGET_MS:
            verdicts.append(f"{p['plan']}: IK median {k['solve_ms_median']:.2f} ms > {IK_MEDIAN_TARGET_MS:g} ms")
        for name, c in p["controllers"].items():
            if c["holes_beating_bound"]:
                verdicts.append(f"{p['plan']}: {name} beats the bound on {c['holes_beating_bound']} holes")
    report["verdicts"] = verdicts
    print(_markdown(report))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(report, fh, indent=2)
        progress(f"wrote {args.json}")
    return 1 if verdicts else 0
