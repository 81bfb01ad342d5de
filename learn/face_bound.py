"""How much the face costs: the fastest face-respecting move found, against the time-optimal bound.

`boomd.bound` gives the least steps any controller could need for a hole if every joint ran
straight to the best reaching posture at a_max. It does not know the face: on a long lateral move
from the last collar the swing's arc carries the bit forward, and the straight joint-space move
goes hundreds of millimetres into the rock (ik-synchronized without the keep-out: up to 874 mm on
the held-out HIL plan). A move that keeps the bit behind the face plane must retract the slow
prismatic joints while the boom swings through the middle, and that takes time the bound does
not count.

This module searches for that time directly: per hole, a whole trajectory of joint rates (the
same model as the bound: |rate_j| ≤ a_max_j, joint ranges, no slew or valves) that reaches the
hole within the 10 mm metric after T steps while the bit stays behind the face plane
(`boomd.task.face_plane_x_mm`) before the collar is reached, by gradient descent on the rate
sequence (torch, every hole of a plan in one batch), at a ladder of T from 1.1× the bound up. A local search finds
a feasible trajectory or not; what it finds is an upper estimate of the face-respecting optimum
and a lower bound is not claimed. Where it needs more than 1.5× the bound, the issue's speed
target and its face target pull against each other on that hole for any controller this search
can stand for.

`python -m learn.face_bound search --plan P --starts HIL.json … --json F` searches;
`python -m learn.face_bound table F …` prints the tables (results/face-bound/make.sh).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from boomd.kinematics import forward
from boomd.model import load_model
from boomd.plans import load_plan
from boomd.task import ALIGN_TOL_MM, CONTROL_HZ, face_plane_x_mm
from sim_bridge.hil_report import TARGETS

FACE_TOL_MM = TARGETS["face_overshoot_mm_max"]  # the precision issue's face must-show (the HIL report's targets)
SLEW_TOL = 0.02  # a rate change may exceed the slew step by this fraction of it (the limit layer would clip 2 %)


def _rollout(model, q0, z, active, a_max, dt):
    """Postures (holes, T+1, 8) from start postures q0 under rates a_max·tanh(z), zero after each hole's T."""
    u = torch.tanh(z) * a_max * active[..., None]
    q = q0[:, None, :] + torch.cumsum(u * dt, dim=1)
    return torch.cat([q0[:, None, :], q], dim=1)


def _slew_excess(z, active, a_max, slew):
    """Per step and joint, how far the rate's change exceeds the slew step (in slew steps; ≤ 0 within
    it), from rest before the first step; after each hole's T the rates are zero and not counted."""
    u = torch.tanh(z) * a_max * active[..., None]
    du = torch.diff(u, dim=1, prepend=torch.zeros_like(u[:, :1]))
    return (du.abs() - slew) / slew * active[..., None]


def _errors(model, q, collar, toe):
    """Collar and toe error (mm) and the bit's x for postures q (holes, T, 8)."""
    n, t, j = q.shape
    pose = forward(model, q.reshape(n * t, j), xp=torch)
    length = torch.linalg.norm(toe - collar, dim=-1)
    tip = pose.tip_mm.reshape(n, t, 3)
    preview = pose.preview_point_mm(length.repeat_interleave(t)).reshape(n, t, 3)
    dc = torch.linalg.norm(tip - collar[:, None, :], dim=-1)
    dp = torch.linalg.norm(preview - toe[:, None, :], dim=-1)
    return dc, dp, tip[..., 0]


def search(model, q0, collar, toe, steps, init_q, iterations: int = 800, lr: float = 0.05, face_weight: float = 1.0,
           slew_step=None, return_rates: bool = False):
    """One batched search: per hole, rates over its own `steps` that reach the hole behind the face,
    with `slew_step` (per joint, per cycle) also within the slew limit from rest.
    Returns (feasible per hole, final collar / toe errors, face overshoot mm[, rates (holes, T, 8)])."""
    dt = 1.0 / CONTROL_HZ
    dtype = torch.float64
    slew = None if slew_step is None else torch.as_tensor(np.asarray(slew_step, float), dtype=dtype)
    q0 = torch.as_tensor(q0, dtype=dtype)
    collar, toe = torch.as_tensor(collar, dtype=dtype), torch.as_tensor(toe, dtype=dtype)
    a_max = torch.as_tensor(model.a_max, dtype=dtype)
    q_min, q_max = torch.as_tensor(model.q_min, dtype=dtype), torch.as_tensor(model.q_max, dtype=dtype)
    steps_t = torch.as_tensor(steps, dtype=torch.long)
    horizon = int(steps_t.max())
    active = (torch.arange(horizon)[None, :] < steps_t[:, None]).to(dtype)
    # start on the straight joint-space line to a reaching posture (the bound's), at the pace that
    # arrives in each hole's T: the search then bends it behind the face
    pace = (torch.as_tensor(init_q, dtype=dtype) - q0) / (steps_t[:, None].to(dtype) * dt * a_max)
    pace = torch.clamp(pace, -0.95, 0.95)[:, None, :].repeat(1, horizon, 1)
    if slew is not None:  # from rest: ramp up to the pace within the slew limit, the steps lost made up after
        ramp = torch.clamp((torch.arange(horizon, dtype=dtype)[None, :, None] + 1) * slew / a_max, max=1.0)
        pace = pace * ramp
        lost = ((1.0 - ramp) * pace.sign() * pace.abs().amax(1, keepdim=True)).sum(1, keepdim=True)
        pace = torch.clamp(pace + lost / torch.clamp(steps_t[:, None, None].to(dtype) - 5, min=1.0) * (ramp >= 1.0), -0.95, 0.95)
    z = torch.atanh(pace).contiguous().requires_grad_(True)
    plane = face_plane_x_mm(collar[:, 0], forward(model, q0, xp=torch).tip_mm[:, 0], xp=torch)
    opt = torch.optim.Adam([z], lr=lr)
    last = torch.arange(q0.shape[0]), steps_t
    for i in range(iterations):
        # continuation: reach first, then the face's weight grows geometrically to face_weight
        w_face = face_weight * 10.0 ** (-4.0 * (1.0 - min(1.0, i / (0.7 * iterations))))
        q = _rollout(model, q0, z, active, a_max, dt)
        dc, dp, x = _errors(model, q[:, 1:], collar, toe)
        end_c, end_p = dc[last[0], last[1] - 1], dp[last[0], last[1] - 1]
        # squared, in units of the tolerance: smooth near the goal, and neither term swamps the other
        reach = (torch.relu(end_c - 0.8 * ALIGN_TOL_MM) ** 2 + torch.relu(end_p - 0.8 * ALIGN_TOL_MM) ** 2) / ALIGN_TOL_MM ** 2
        before = (dc.detach() > ALIGN_TOL_MM).to(dtype) * active
        face = w_face * (torch.relu(x - plane[:, None] + 0.2) ** 2 * before).sum(1) / FACE_TOL_MM ** 2
        span = (q_max - q_min)
        outside = ((torch.relu(q - q_max) + torch.relu(q_min - q)) / span).sum((1, 2)) * 1e3
        loss = (reach + face + outside).sum()
        if slew is not None:
            loss = loss + 10.0 * w_face * (torch.relu(_slew_excess(z, active, a_max, slew)) ** 2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        q = _rollout(model, q0, z, active, a_max, dt)
        dc, dp, x = _errors(model, q[:, 1:], collar, toe)
        end_c, end_p = dc[last[0], last[1] - 1], dp[last[0], last[1] - 1]
        before = (dc > ALIGN_TOL_MM) & active.bool()
        over = torch.where(before, x - plane[:, None], torch.full_like(x, -math.inf)).amax(1).clamp(min=0.0)
        in_range = ((q <= q_max + 1e-6) & (q >= q_min - 1e-6)).all(-1).all(-1)
        ok = (end_c <= ALIGN_TOL_MM) & (end_p <= ALIGN_TOL_MM) & (over <= FACE_TOL_MM) & in_range
        if slew is not None:
            ok = ok & (_slew_excess(z, active, a_max, slew) <= SLEW_TOL).all(-1).all(-1)
        rates = (torch.tanh(z) * a_max * active[..., None]).numpy()
    found = ok.numpy(), end_c.numpy(), end_p.numpy(), over.numpy()
    return (*found, rates) if return_rates else found


def demonstrations(model, pairs: int, seed: int, factor: float = 1.1, iterations: int = 800, batch: int = 96,
                   slew_step=None, progress=None) -> dict:
    """Face-respecting moves to learn from: `pairs` moves between two holes drawn from the training
    distribution (`boomd.plans.sample_holes`; the start posture reaches the first from home by bounded
    DLS), each searched at `factor` × its bound. Returns, per step of every move found before it
    reaches the hole, the posture, the hole, the face plane, the rate before and the rate (arrays)."""
    from boomd import ik
    from boomd.bound import UnreachableHole, time_optimal
    from boomd.plans import sample_holes

    rng = np.random.default_rng(seed)
    holes = sample_holes(rng, 2 * pairs)
    starts, goals = holes[:pairs], holes[pairs:]
    q0, collar, toe, bound_q, bound_steps = [], [], [], [], []
    for a, b in zip(starts, goals):
        q, ec, ep, _ = ik.solve_batch(model, a.collar_mm, a.toe_mm, model.home[None])
        if max(ec[0], ep[0]) > ALIGN_TOL_MM:
            continue
        try:
            bd = time_optimal(model, b.collar_mm, b.toe_mm, q[0], tol_mm=ALIGN_TOL_MM)
        except UnreachableHole:
            continue
        if bd.steps < 2:
            continue
        q0.append(q[0]), collar.append(b.collar_mm), toe.append(b.toe_mm), bound_q.append(bd.q), bound_steps.append(bd.steps)
    q0, collar, toe, bound_q, bound_steps = map(np.array, (q0, collar, toe, bound_q, bound_steps))
    order = np.argsort(bound_steps)  # batches of similar length: a batch steps as long as its longest move
    q0, collar, toe, bound_q, bound_steps = q0[order], collar[order], toe[order], bound_q[order], bound_steps[order]
    out = {k: [] for k in ("q", "collar", "toe", "face_x_mm", "previous", "rates")}
    dt = 1.0 / CONTROL_HZ
    for lo in range(0, len(q0), batch):
        sl = slice(lo, lo + batch)
        steps = np.ceil(factor * bound_steps[sl]).astype(int)
        ok, *_, rates = search(model, q0[sl], collar[sl], toe[sl], steps, bound_q[sl], iterations, slew_step=slew_step,
                               return_rates=True)
        for i in np.flatnonzero(ok):
            u = rates[i, : steps[i]]
            q = q0[sl][i] + np.concatenate([np.zeros((1, model.n_joints)), np.cumsum(u * dt, axis=0)[:-1]])
            pose = forward(model, q)
            length = np.linalg.norm(toe[sl][i] - collar[sl][i])
            far = (np.linalg.norm(pose.tip_mm - collar[sl][i], axis=-1) > ALIGN_TOL_MM) | \
                  (np.linalg.norm(pose.preview_point_mm(length) - toe[sl][i], axis=-1) > ALIGN_TOL_MM)
            plane = float(face_plane_x_mm(collar[sl][i][0], forward(model, q0[sl][i]).tip_mm[0]))
            k = int(far.sum())
            out["q"].append(q[far]), out["rates"].append(u[far])
            out["previous"].append(np.concatenate([np.zeros((1, model.n_joints)), u[:-1]])[far])
            out["collar"].append(np.repeat(collar[sl][i][None], k, 0)), out["toe"].append(np.repeat(toe[sl][i][None], k, 0))
            out["face_x_mm"].append(np.full(k, plane))
        if progress:
            progress(min(lo + batch, len(q0)), len(q0), int(ok.sum()))
    return {k: np.concatenate(v) for k, v in out.items()}


LADDER = (1.1, 1.25, 1.5, 2.0, 2.5)  # multiples of the bound tried, smallest first


def face_respecting_factor(model, q0, collar, toe, bound_steps, bound_q, ladder=LADDER, iterations: int = 800,
                           slew_step=None, progress=None) -> np.ndarray:
    """Per hole, the smallest multiple of the bound on the ladder at which the search found a
    face-respecting move (each rung searched only for the holes still open); NaN where none."""
    bound_steps = np.maximum(np.asarray(bound_steps, int), 1)
    found = np.full(len(bound_steps), np.nan)
    for rung, factor in enumerate(ladder):
        open_ = np.flatnonzero(~np.isfinite(found))
        if open_.size == 0:
            break
        steps = np.ceil(factor * bound_steps[open_]).astype(int)
        ok, *_ = search(model, q0[open_], collar[open_], toe[open_], steps, bound_q[open_], iterations, slew_step=slew_step)
        found[open_[ok]] = factor
        if progress:
            progress(rung + 1, len(ladder), factor, int(ok.sum()), int(open_.size))
    return found


def run_search(args) -> int:
    from boomd.bound import time_optimal

    torch.set_num_threads(1)
    model = load_model()
    slew_step = None
    if args.slew:
        from boomd.limits import packaged_output_stage

        slew_step = packaged_output_stage(model, 1.0 / CONTROL_HZ)[0].slew_step
    plan = load_plan(args.plan)
    holes = {h.id: h for h in plan.holes}
    runs = {}
    for path in args.starts:
        data = json.loads(Path(path).read_text())
        per = [h for h in data["holes"] if h["id"] in holes]
        missing = [h["id"] for h in data["holes"] if h["id"] not in holes]
        if missing:
            raise SystemExit(f"{path}: holes {', '.join(missing)} are not in plan {args.plan}")
        t0 = time.perf_counter()
        q0 = np.array([h["start_q"] for h in per])
        collar = np.array([holes[h["id"]].collar_mm for h in per])
        toe = np.array([holes[h["id"]].toe_mm for h in per])
        # seeded with the controller's final posture, as the evaluations' own bound is
        bounds = [time_optimal(model, c, t, q, known=np.array([h["final_q"]]), tol_mm=ALIGN_TOL_MM)
                  for c, t, q, h in zip(collar, toe, q0, per)]
        found = face_respecting_factor(model, q0, collar, toe, [b.steps for b in bounds], np.array([b.q for b in bounds]),
                                       iterations=args.iterations, slew_step=slew_step,
                                       progress=lambda r, n, f, k, m: print(f"{path}: {r}/{n} at {f:g}x the bound: {k} of {m} "
                                                                            "open holes found", file=sys.stderr, flush=True))
        controller = data.get("controller")
        runs[path] = {"controller": controller.get("name") if isinstance(controller, dict) else controller, "seconds": round(time.perf_counter() - t0, 1), "holes": [
            {"id": h["id"], "bound_steps": b.steps, "run_bound_steps": h.get("time_optimal_steps"),
             "face_respecting_factor": None if not np.isfinite(f) else float(f),
             "steps_to_align": h.get("steps_to_align"), "face_overshoot_mm": h.get("face_overshoot_mm")}
            for h, b, f in zip(per, bounds, found)]}
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"plan": args.plan, "iterations": args.iterations, "ladder": list(LADDER),
                               "slew": bool(args.slew), "runs": runs}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


def _mean_factor(holes) -> tuple[float, int]:
    """The mean of per-hole rungs found (a hole with none counts as the top rung, flagged by the count)."""
    f = [h["face_respecting_factor"] for h in holes]
    return float(np.mean([x if x is not None else LADDER[-1] for x in f])), sum(x is None for x in f)


def _name(run, src) -> str:
    c = run.get("controller")
    return (c.get("name") if isinstance(c, dict) else c) or Path(src).stem


def table(paths) -> str:
    """The page: per search file and start set, the mean rung, beside the run's own steps / bound."""
    files = [(Path(p), json.loads(Path(p).read_text())) for p in paths]
    lines = ["| search | starts from the run of | holes at 1.1x / 1.25x / 1.5x / 2x / 2.5x / none | mean x bound found "
             "(upper estimate) | the run: steps / bound (HIL) | search s |", "|---|---|---|---:|---:|---:|"]
    for path, data in files:
        what = "rates and slew (the limit layer)" if data["slew"] else "rates only (the bound's model)"
        for src, run in data["runs"].items():
            holes = run["holes"]
            counts = [sum(h["face_respecting_factor"] == r for h in holes) for r in LADDER]
            mean, none = _mean_factor(holes)
            ratios = [h["steps_to_align"] / h["run_bound_steps"] for h in holes if h["steps_to_align"] and h["run_bound_steps"]]
            lines.append(f"| {what} (`{path.name}`) | `{_name(run, src)}` (`{Path(src).name}`) | "
                         f"{' / '.join(map(str, counts))} / {none} | {mean:.2f}{' (+)' if none else ''} | "
                         f"{np.mean(ratios):.2f} | {run['seconds']:.0f} |")
    first = files[0][1]["runs"]
    ids = [h["id"] for h in next(iter(first.values()))["holes"]]
    head, cols = ["hole"], []
    for _, data in files:
        tag = "rates and slew" if data["slew"] else "rates only"
        for src, run in data["runs"].items():
            byid = {h["id"]: h for h in run["holes"]}
            head.append(f"`{_name(run, src)}` starts, {tag}: bound / x found")
            cols.append([f"{byid[i]['bound_steps']} / {byid[i]['face_respecting_factor'] or '-'}" for i in ids])
    for src, run in first.items():
        byid = {h["id"]: h for h in run["holes"]}
        head.append(f"`{_name(run, src)}` in HIL: steps / bound, face mm")
        cols.append([(f"{byid[i]['steps_to_align']} / {byid[i]['run_bound_steps']}" if byid[i]["steps_to_align"] else "-")
                     + f", {byid[i]['face_overshoot_mm']:.1f}" for i in ids])
    per = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    per += ["| " + " | ".join([i] + [c[k] for c in cols]) + " |" for k, i in enumerate(ids)]
    return "\n".join(lines) + "\n\nPer hole:\n\n" + "\n".join(per) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learn.face_bound", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("search", help="search face-respecting moves for the holes of evaluation or HIL runs")
    s.add_argument("--plan", required=True, help="drill plan YAML")
    s.add_argument("--starts", required=True, nargs="+",
                   help="evaluation or HIL JSON files whose per-hole start_q (and final_q, the bound's seed) are used")
    s.add_argument("--iterations", type=int, default=800, help="gradient steps per search")
    s.add_argument("--no-slew", dest="slew", action="store_false",
                   help="leave out the limit layer's slew limit (the bound's own model: rates only)")
    s.add_argument("--json", required=True, help="output JSON file")
    d = sub.add_parser("demos", help="face-respecting moves between training-distribution holes, to learn from")
    d.add_argument("--pairs", type=int, default=96)
    d.add_argument("--seed", type=int, default=7001, help="hole draws (not the held-out plans' seeds)")
    d.add_argument("--factor", type=float, default=1.1, help="each move searched at this multiple of its bound")
    d.add_argument("--iterations", type=int, default=800)
    d.add_argument("--out", required=True, help="output .npz")
    t = sub.add_parser("table", help="the markdown tables of search JSON files")
    t.add_argument("files", nargs="+")
    args = p.parse_args(argv)
    if args.cmd == "table":
        print(table(args.files), end="")
        return 0
    if args.cmd == "demos":
        from boomd.limits import packaged_output_stage

        torch.set_num_threads(1)
        model = load_model()
        data = demonstrations(model, args.pairs, args.seed, args.factor, args.iterations,
                              slew_step=packaged_output_stage(model, 1.0 / CONTROL_HZ)[0].slew_step,
                              progress=lambda done, n, k: print(f"demos: {done}/{n} moves searched, {k} found in the last batch",
                                                                file=sys.stderr, flush=True))
        np.savez_compressed(args.out, **data, meta=json.dumps(vars(args)))
        print(f"wrote {args.out}: {len(data['q'])} steps")
        return 0
    return run_search(args)


if __name__ == "__main__":
    sys.exit(main())
