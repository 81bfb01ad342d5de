"""results/hil/README.md from the committed HIL JSON files: tables, verdicts and commands.

Every figure in the page is read from a `boomd demo --json` file (and the kinematic run that
`--compare-kinematic` embeds in it), so the page cannot drift from the runs; the run list below
is also where the commands come from. `python -m sim_bridge.hil_report --commands` prints them,
`python -m sim_bridge.hil_report --out results/hil/README.md` writes the page.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_bridge.hil import RATIO_KEYS

RESULTS_DIR = Path("results/hil")
PLAN = RESULTS_DIR / "heldout-seed606-n30.yaml"
DEFAULT_PLAN = "boomd/data/plans/face-6x6-default.yaml"
NO_COMPENSATION = "output.deadband_compensation=false"
IDEAL_BRIDGE = "sim_bridge/data/bridge-ideal.yaml"
# The precision issue's must-show for the HIL loop (what the runs are judged against, not a result).
TARGETS = {"eps_current_mm": 0.5, "eps_preview_mm": 0.8, "worst_mm": 1.5, "daemon_aligned_fraction": 1.0,
           "steps_ratio_to_bound_mean": 1.5, "face_overshoot_mm_max": 0.5}
# ... and for the kinematic `boomd eval` of the shipped policy on the held-out 100-hole plan from home.
KINEMATIC_TARGETS = {"eps_current_mm": 0.05, "eps_preview_mm": 0.05, "aligned_fraction": 1.0, "steps_ratio_to_bound_mean": 1.15}


@dataclass(frozen=True)
class Run:
    stem: str           # results/hil/<stem>.json / .txt / .png
    controller: str     # the --controller spec
    what: str           # the row's description
    ideal: bool = False  # ideal actuators (bridge-ideal.yaml)
    kinematic: bool = False  # --compare-kinematic (and a PNG)
    settings: tuple = ()  # daemon config changes (`boomd demo --set`), e.g. compensation off
    plan: str = str(PLAN)

    def command(self) -> str:
        parts = [f"boomd demo --plan {self.plan} --controller {self.controller}"]
        parts += [f"--set {s}" for s in self.settings]
        if self.ideal:
            parts.append(f"--bridge-config {IDEAL_BRIDGE}")
        if self.kinematic:
            parts.append("--compare-kinematic")
        parts.append(f"--log-dir /tmp/hil-{self.stem} --json {RESULTS_DIR / self.stem}.json")
        if self.kinematic:
            parts.append(f"--png {RESULTS_DIR / self.stem}.png")
        parts.append(f"--quiet > {RESULTS_DIR / self.stem}.txt")
        return " ".join(parts)


CANDIDATE = "policy:default"
# The paper's learner (DSAC-T, DH + preview, 5e4 iterations), exported by policies/make-dsac-t.sh.
DSAC_T = "policy:policies/alt/dsac-t-dh-preview-5e4.npz"
NO_KEEP_OUT = "output.keep_out=false"
NO_FINISH = "finish.enabled=false"
RUNS = (
    Run("policy-default-hil", CANDIDATE, "HIL, bridge as specified, packaged output stage (finish, compensation, "
        "keep-out on)", kinematic=True),
    Run("policy-default-nofinish", CANDIDATE, "HIL, bridge as specified, finish off (the policy's own approach)",
        settings=(NO_FINISH,)),
    Run("policy-default-nocomp", CANDIDATE, "HIL, bridge as specified, compensation off", settings=(NO_COMPENSATION,)),
    Run("policy-default-nokeepout", CANDIDATE, "HIL, bridge as specified, keep-out off (the policy alone at the face)",
        settings=(NO_KEEP_OUT,)),
    Run("policy-default-nokeepout-nocomp", CANDIDATE, "HIL, bridge as specified, compensation off, keep-out off",
        settings=(NO_KEEP_OUT, NO_COMPENSATION)),  # resolved-rate's row of the same settings has its twin
    Run("policy-default-ideal", CANDIDATE, "HIL, ideal actuators", ideal=True),
    Run("resolved-rate-hil", "resolved-rate", "HIL, bridge as specified, packaged output stage", kinematic=True),
    Run("resolved-rate-nofinish", "resolved-rate", "HIL, bridge as specified, finish off", settings=(NO_FINISH,)),
    Run("resolved-rate-nocomp", "resolved-rate", "HIL, bridge as specified, compensation off", settings=(NO_COMPENSATION,)),
    Run("resolved-rate-nokeepout", "resolved-rate", "HIL, bridge as specified, keep-out off", settings=(NO_KEEP_OUT,)),
    Run("resolved-rate-nokeepout-nocomp", "resolved-rate", "HIL, bridge as specified, compensation off, keep-out off",
        settings=(NO_KEEP_OUT, NO_COMPENSATION)),
    Run("resolved-rate-ideal", "resolved-rate", "HIL, ideal actuators", ideal=True),
    Run("ik-synchronized-hil", "ik-synchronized", "HIL, bridge as specified, packaged output stage"),
    Run("ik-synchronized-nokeepout", "ik-synchronized", "HIL, bridge as specified, keep-out off",
        settings=(NO_KEEP_OUT,)),
    Run("dsac-t-hil", DSAC_T, "HIL, bridge as specified, packaged output stage: the paper's learner "
        "(DSAC-T, 5e4 iterations, the best seed of the 5e4 DSAC-T grids)", kinematic=True),
    Run("dsac-t-nofinish", DSAC_T, "HIL, bridge as specified, finish off (DSAC-T's own approach)",
        settings=(NO_FINISH,)),
    Run("policy-default-defaultplan", CANDIDATE, "HIL, default plan, packaged output stage", plan=DEFAULT_PLAN),
    Run("resolved-rate-defaultplan", "resolved-rate", "HIL, default plan, packaged output stage", plan=DEFAULT_PLAN),
)


@dataclass(frozen=True)
class KinematicRun:
    """A `boomd eval` on the held-out plan, sequential starts, on a kinematic backend: the policy alone at
    the face, with the daemon's keep-out (`guarded`) and without it (`limited`), no valves."""

    stem: str
    controller: str
    backend: str  # "guarded" (limit layer and keep-out) or "limited" (limit layer only)

    def command(self) -> str:
        return (f"boomd eval --plan {PLAN} --controller {self.controller} --start sequential --backend {self.backend} "
                f"--quiet --json {RESULTS_DIR / self.stem}.json > {RESULTS_DIR / self.stem}.txt")


KINEMATIC_RUNS = tuple(KinematicRun(f"{stem}-kinematic-{backend}", controller, backend)
                       for stem, controller in (("policy-default", "policy:default"), ("resolved-rate", "resolved-rate"),
                                                ("ik-synchronized", "ik-synchronized"))
                       for backend in ("guarded", "limited"))


def kinematic_face(results_dir: Path, loaded=()) -> list[str]:
    """The face must-show on the kinematic model (the policy alone, no valves): keep-out on and off; a
    row whose policy weights differ from the HIL rows' of the same spec is marked stale."""
    rows = [(run, json.loads((results_dir / f"{run.stem}.json").read_text())) for run in KINEMATIC_RUNS
            if (results_dir / f"{run.stem}.json").exists()]
    if not rows:
        return []
    stale = _stale_rows(list(loaded) + rows)
    t = TARGETS["face_overshoot_mm_max"]
    out = ["", "Kinematic (`boomd eval`, held-out plan, sequential starts, no valves): the face with the daemon's keep-out "
           "(`--backend guarded`: the packaged limit layer and keep-out, on the daemon's own valve-flow estimate) and without "
           f"it (`--backend limited`); face overshoot target ≤ {t:g} mm:", "",
           "| controller | backend | ε_current / ε_preview mm | aligned (≤ 10 mm) | steps / bound | face overshoot max mm | met |",
           "|---|---|---|---:|---:|---:|---|"]
    for run, r in rows:
        s = r["summary"]
        face = s.get("face_overshoot_mm_max") or 0.0
        out.append(f"| `{run.controller}` | {run.backend} (`{run.stem}.*`){' **stale: rerun**' if run.stem in stale else ''} | "
                   f"{s['eps_current_mm']:.3g} / {s['eps_preview_mm']:.3g} | "
                   f"{_pct(s['aligned_fraction'])} | {_g(s.get('steps_ratio_to_bound_mean'))} | {face:.3g} | "
                   f"{'yes' if face <= t else '**no**'} |")
    return out


def all_commands() -> list[str]:
    return [run.command() for run in RUNS] + [run.command() for run in KINEMATIC_RUNS]


def _pm(s, key):
    return f"{s[key]:.3g} ± {s[key + '_std']:.3g}"


def _g(x, digits=3):
    return "-" if x is None else f"{x:.{digits}g}"


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f} %"


def _row(label, what, s, bold=False, daemon_aligned=None):
    b = "**" if bold else ""
    reversals = s.get("sign_reversals_per_joint_mean")
    cells = [label, what, f"{b}{_pm(s, 'eps_current_mm')}{b}", f"{b}{_pm(s, 'eps_preview_mm')}{b}",
             f"{_g(s['eps_current_mm_max'])} / {_g(s['eps_preview_mm_max'])}",
             _pct(s["aligned_fraction"]), f"{b}{_pct(s.get('precise_fraction'))}{b}", _pct(daemon_aligned),
             "-" if s["steps_to_align_mean"] is None else f"{s['steps_to_align_mean']:.1f}",
             "-" if s.get("steps_to_precision_mean") is None else f"{s['steps_to_precision_mean']:.1f}",
             _g(s.get("steps_ratio_to_bound_mean")),
             f"{s['moving_steps_integrated_mean']:.1f} / {s['moving_steps_hierarchical_mean']:.1f}",
             "-" if reversals is None else f"{sum(reversals) / len(reversals):.1f}",
             _g(s.get("face_overshoot_mm_max"))]
    return "| " + " | ".join(cells) + " |"


def daemon_aligned_fraction(result: dict) -> float | None:
    holes = result.get("holes") or []
    return sum(1 for h in holes if h.get("daemon_aligned")) / len(holes) if holes else None


def verdict(result: dict) -> str:
    """Which of the precision issue's HIL targets a run meets, with its figures."""
    s, t = result["summary"], TARGETS
    worst = max(s["eps_current_mm_max"], s["eps_preview_mm_max"])
    aligned = daemon_aligned_fraction(result) or 0.0
    ratio = s.get("steps_ratio_to_bound_mean")
    overshoot = s.get("face_overshoot_mm_max") or 0.0
    checks = [(f"ε_current {s['eps_current_mm']:.3g} mm (≤ {t['eps_current_mm']:g})", s["eps_current_mm"] <= t["eps_current_mm"]),
              (f"ε_preview {s['eps_preview_mm']:.3g} mm (≤ {t['eps_preview_mm']:g})", s["eps_preview_mm"] <= t["eps_preview_mm"]),
              (f"worst {worst:.3g} mm (≤ {t['worst_mm']:g})", worst <= t["worst_mm"]),
              (f"ALIGNED at precision {100 * aligned:.1f} % (100 %)", aligned >= t["daemon_aligned_fraction"]),
              (f"steps / bound {_g(ratio)} (≤ {t['steps_ratio_to_bound_mean']:g})",
               ratio is not None and ratio <= t["steps_ratio_to_bound_mean"]),
              (f"face overshoot {overshoot:.3g} mm (≤ {t['face_overshoot_mm_max']:g})", overshoot <= t["face_overshoot_mm_max"])]
    met = [text for text, ok in checks if ok]
    missed = [text for text, ok in checks if not ok]
    if not missed:
        return "meets all six: " + "; ".join(met)
    return "misses " + "; ".join(missed) + (" — meets " + "; ".join(met) if met else "")


def with_ratio(result: dict) -> dict:
    """The holes with each one's steps / bound as `ratio` (as boomd.evaluate's summary: aligned holes with a
    bound; None otherwise), for paired_difference on the metric the issue's speed target is written in."""
    ratio = lambda h: h["steps_to_align"] / h["time_optimal_steps"] if h.get("steps_to_align") is not None and h.get("time_optimal_steps") else None  # noqa: E731
    return {"holes": [dict(h, ratio=ratio(h)) for h in result["holes"]]}


def paired_difference(first: dict, second: dict, key: str, resamples: int = 10000) -> tuple[float, float, float, int] | None:
    """Per hole (matched by id), first's `key` minus second's: the mean and its 95 % bootstrap interval, and the
    number of holes. Why: 30 holes' means differ by noise too; an interval holding 0 means the plan cannot tell
    the two apart, whichever mean is lower."""
    b = {h["id"]: h.get(key) for h in second["holes"]}
    diffs = np.array([h[key] - b[h["id"]] for h in first["holes"]
                      if h.get(key) is not None and b.get(h["id"]) is not None], dtype=float)
    if diffs.size == 0:
        return None
    draws = np.random.default_rng(0).integers(0, diffs.size, (resamples, diffs.size))
    low, high = np.percentile(diffs[draws].mean(axis=1), [2.5, 97.5])
    return float(diffs.mean()), float(low), float(high), int(diffs.size)


def comparison(loaded) -> list[str]:
    """The shipped policy against resolved-rate, each with its best output-stage setting (the issue's
    second must-show): accuracy, steps to align, moving steps within 1.1×."""
    def best(controller):
        rows = [(run, r) for run, r in loaded if run.controller == controller and not run.ideal and run.plan == str(PLAN)]
        if not rows:
            return None
        return min(rows, key=lambda x: (-(daemon_aligned_fraction(x[1]) or 0.0),
                                        x[1]["summary"]["eps_current_mm"] + x[1]["summary"]["eps_preview_mm"]))
    p, rr = best(CANDIDATE), best("resolved-rate")
    if p is None or rr is None:
        return []
    ps, rs = p[1]["summary"], rr[1]["summary"]
    moving = ps["moving_steps_integrated_mean"] / rs["moving_steps_integrated_mean"]
    rows = [("as accurate (ε_current)", ps["eps_current_mm"] <= rs["eps_current_mm"], f"{ps['eps_current_mm']:.3g} vs {rs['eps_current_mm']:.3g} mm", "current_mm"),
            ("as accurate (ε_preview)", ps["eps_preview_mm"] <= rs["eps_preview_mm"], f"{ps['eps_preview_mm']:.3g} vs {rs['eps_preview_mm']:.3g} mm", "preview_mm"),
            ("as fast (steps to align)", ps["steps_to_align_mean"] <= rs["steps_to_align_mean"],
             f"{ps['steps_to_align_mean']:.1f} vs {rs['steps_to_align_mean']:.1f}", "steps_to_align"),
            ("moves no more (moving steps ≤ 1.1×)", moving <= 1.1, f"{moving:.2f}×", "moving_steps_integrated")]

    def interval(key):
        d = paired_difference(p[1], rr[1], key)
        return "-" if d is None else f"{d[0]:+.3g} [{d[1]:+.3g}, {d[2]:+.3g}] ({d[3]} holes)"
    out = ["", f"Shipped policy (`{p[0].stem}`) against resolved-rate (`{rr[0].stem}`), each with its best "
           "output-stage setting (most holes ALIGNED, then the smaller ε_current + ε_preview). The last column is "
           "the per-hole difference, policy − resolved-rate, on the same holes (the same targets, each run from its own sequential starts): its mean and 95 % bootstrap interval "
           "(an interval holding 0: this plan cannot tell the two apart; the must-show is on the means):", "",
           "| must-show | met | figures | per hole, policy − resolved-rate |", "|---|---|---|---|"]
    out += [f"| {what} | {'yes' if ok else '**no**'} | {figures} | {interval(key)} |" for what, ok, figures, key in rows]
    return out


def _controller_label(result: dict) -> str:
    c = result["controller"]
    if "path" not in c:
        return f"`{c['name']}`"
    path = Path(c["path"])
    try:
        path = path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        pass
    return f"`{c['name']}` (`{path}`, sha256 {c['sha256'][:8]}…, weights {c['weights_sha256'][:8]}…)"


def _stale_rows(loaded) -> list[str]:
    """Runs whose policy file (weights) differs from the first run of the same controller spec: a row
    left from before a new policy was shipped under the same name (`policy:default`)."""
    first, stale = {}, []
    for run, r in loaded:
        weights = r["controller"].get("weights_sha256")
        if weights is None:
            continue
        if first.setdefault(run.controller, weights) != weights:
            stale.append(run.stem)
    return stale


def build(results_dir: Path = RESULTS_DIR) -> str:
    loaded = []
    for run in RUNS:
        path = results_dir / f"{run.stem}.json"
        if path.exists():
            loaded.append((run, json.loads(path.read_text())))
    if not loaded:
        raise SystemExit(f"no HIL JSON files in {results_dir}")
    first = loaded[0][1]
    tol = first["tol_mm"]
    from boomd.config import packaged_precision_mm

    precision = packaged_precision_mm()
    out = ["# HIL accuracy: the daemon through CAN on the simulated boom", "",
           "Generated by `results/hil/make-report.sh` (`python -m sim_bridge.hil_report`) from the JSON files "
           "here; edit the runs in `sim_bridge/hil_report.py`, not this page.", "",
           f"Held-out plan: `{PLAN.name}` (plan `{first['plan']}`), drawn from the training-target distribution "
           "(`boomd plan sample --seed 606 --holes 30`), each hole from where the last ended "
           f"(`--start {first['start']}`, the first from home). Errors are the true ones, from the simulated "
           "boom's posture (MuJoCo), at the moment the operator panel moves on. Controllers:", ""]
    seen = set()
    for run, r in loaded:
        if run.controller not in seen:
            seen.add(run.controller)
            out.append(f"- {_controller_label(r)}")
    stale = _stale_rows(loaded)
    if stale:
        out += ["", "**Stale rows** (their JSON was made with another policy file than the first row of the same "
                "controller; rerun them): " + ", ".join(f"`{stem}`" for stem in stale) + "."]
    out += ["",
            "The daemon (`boomd.daemon`, packaged config) reads the bridge's feedback frames through the DBC "
            "codec (E2E checked), runs the controller at 10 Hz, passes it through the limit layer and sends the "
            "rate commands. The bridge as specified (`sim_bridge/data/bridge.yaml`) adds valve dead time, "
            "deadband, gain error, saturation and lag, encoder quantisation and noise, and gravity; "
            f"`{IDEAL_BRIDGE}` removes the actuator effects. Near the hole the finish stage "
            "(`boomd/controllers/finish.py`, config `finish:`) takes over from the controller. The daemon goes to "
            "ALIGNED only once its own (encoder) collar and toe errors are within the packaged precision "
            f"({precision[0]:g} / {precision[1]:g} mm) and the boom has settled, goes back to SEEKING if the boom "
            "drifts out of twice that, and ends a seek that has not reached precision in `alignment.time_limit_s`. "
            f"`aligned` is the paper's {tol:g} mm metric on the true errors.", "",
            "| controller | run | ε_current mm | ε_preview mm | max current / preview mm | "
            f"aligned (true, ≤ {tol:g} mm) | at precision (true) | ALIGNED (daemon) | steps to align | steps to precision | "
            "steps / time-optimal bound | moving steps integrated / hierarchical | sign reversals per joint and hole | "
            "face overshoot max mm |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for run, r in loaded:
        what = f"{run.what} (`{run.stem}.*`)"
        out.append(_row(f"`{run.controller}`", what, r["summary"], bold=not run.ideal,
                        daemon_aligned=daemon_aligned_fraction(r)))
        if "kinematic" in r:
            k = r["kinematic"]
            out.append(_row(f"`{run.controller}`", f"kinematic `boomd eval` ({k['max_steps']} steps per hole)",
                            k["summary"]))
    t = TARGETS
    out += ["", f"Targets (the precision issue, HIL rows): ε_current ≤ {t['eps_current_mm']:g} mm, ε_preview ≤ "
                f"{t['eps_preview_mm']:g} mm, worst ≤ {t['worst_mm']:g} mm, the daemon ALIGNED at precision on every "
                f"hole, steps to align ≤ {t['steps_ratio_to_bound_mean']:g}× the time-optimal bound, face overshoot ≤ "
                f"{t['face_overshoot_mm_max']:g} mm.", ""]
    for run, r in loaded:
        line = f"- `{run.controller}`, {run.what}: {verdict(r)}"
        missed = [h["id"] for h in r["holes"] if not h["aligned"]]
        if missed:
            line += f"; true errors never aligned (≤ {tol:g} mm): {', '.join(missed)}"
        timed_out = [h["id"] for h in r["holes"] if not h["daemon_aligned"]]
        if timed_out:
            line += f"; the daemon never reported ALIGNED (the operator moved on): {', '.join(timed_out)}"
        out.append(line + ".")
    out += comparison(loaded)
    out += kinematic_face(results_dir, loaded)
    with_kin = [(run, r) for run, r in loaded if "ratio_to_kinematic" in r]
    if with_kin:
        out += ["", "Ratios HIL / kinematic (`ratio_to_kinematic` in the JSON files):", "",
                "| metric | " + " | ".join(f"`{run.controller}` HIL | kinematic | ratio" for run, _ in with_kin) + " |",
                "|---|" + "---:|---:|---:|" * len(with_kin)]
        for key in RATIO_KEYS:
            cells = []
            for _, r in with_kin:
                cells += [_g(r["summary"].get(key), 4), _g(r["kinematic"]["summary"].get(key), 4),
                          _g(r["ratio_to_kinematic"].get(key))]
            out.append(f"| {key} | " + " | ".join(cells) + " |")
    out += ["", "How to read it:",
            "- `boomd eval` (kinematic) runs every hole for all its steps on the exact model, while the daemon "
            "stops at ALIGNED and holds; so the accuracy ratio compares two different endings, not two boom "
            "models. The ideal-actuator rows separate the daemon's stop rule from the valves, dead time and "
            "quantisation.",
            "- A policy whose final approach asks for rates inside the valve deadband stalls short of the target "
            "in the HIL loop although it converges on the kinematic model; that shows as holes not aligned above.",
            "- `decision_ms_per_step` in the HIL JSON is the daemon's whole cycle (receive and check the "
            "frames, controller, limits, send, log), measured in lock step on a loaded machine; the kinematic "
            "one is the controller alone.",
            "", "Commands (from the repository root; `results/hil/make-report.sh --rerun` runs them, then writes "
            "this page):", "", "```sh",
            f"boomd plan sample --seed 606 --holes 30 --out {PLAN}"]
    out += all_commands()
    out += ["results/hil/make-report.sh", "```", "",
            "The runs are in lock step (`--time-scale max`, the demo's default): bridge and daemon advance "
            "alternately, so the figures are deterministic and do not depend on the machine's load. The `.txt` "
            "files are the demo's output (per-hole table, events); the MCAP logs are not kept here.", ""]
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_bridge.hil_report", description=__doc__.splitlines()[0])
    p.add_argument("--out", help="write the page here (default: print it)")
    p.add_argument("--commands", action="store_true", help="print the run commands, one a line, and exit")
    args = p.parse_args(argv)
    if args.commands:
        print("\n".join(all_commands()))
        return 0
    text = build()
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {os.path.normpath(args.out)}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
