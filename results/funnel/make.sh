#!/usr/bin/env bash
# The slow moves of v7 (the policy shipped when these runs were made), the funnel cost, and resolved-rate's rates learned near the hole
# (the precision issue: speed).
# On a plan drawn from the training-target distribution (not the held-out ones: `boomd plan sample --seed 8086
# --holes 60`, sampled-seed8086-n60.yaml, each seek from where the last ended), behind the packaged limit layer
# (`boomd eval --backend limited`), v7's slowest moves against resolved-rate's are traced: when the toe (preview)
# error is first under 20 mm, how far the collar still is then, and when the collar is. Then v7 fine-tuned with
# `learn.bptt --funnel-weight W --funnel-slope S` (a cost per mm of the bit nearer the collar's x than S × its
# distance from the collar along the face), evaluated here, through HIL on the held-out plan, and from home.
#   results/funnel/make.sh            the page from the JSON files here
#   results/funnel/make.sh --rerun    first the evaluations (and the exports of runs/time/RUN when there); STAGES="hil-true"
#                                     (say) reruns only those (limited, home, hil-true, hil-false), RERUN="v7 RUN…" only these
# Training (~13 min each on one torch thread, shared with a sweep):
#   python -m learn.bptt --out runs/time/RUN --seed SEED --lr 2e-4 --domain-randomization --dr-fraction 0.75
#     --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25
#     --sequential-fraction 0.8 --distance-weight 30 --iterations 1500 --eval-every 500
#     --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-per-move --time-goal bound
#     --face-observation --face-weight 10.0 --funnel-weight W --funnel-slope S --time-weight T
#   RUN bu-w30-f10-n05: SEED 430, W 0.5, S 0.1, T 30 (the first)
#   RUN bu-w60-f10-n05: SEED 431, W 0.5, S 0.1, T 60 (the first was slower: twice the time cost)
#   RUN bu-w30-f10-n025: SEED 432, W 0.25, S 0.05, T 30 (a milder cone)
# Then (a later session) the same recipe without the funnel, with resolved-rate's task rates as labels on the
# rollouts' own states within 300 mm of the collar (`learn.bptt --expert resolved-rate`), in place of
# `--funnel-weight W --funnel-slope S`:
#     --expert resolved-rate --expert-weight E --expert-radius-mm 300
#   RUN be-w10-r300: SEED 440, E 10
#   RUN be-w30-r300: SEED 441, E 30
#   RUN be-w10-r1000: SEED 442, E 10, --expert-radius-mm 1000 (be-w10-r300 met the rule: a wider reach for the labels)
#   RUN be-w10-rall: SEED 443, E 10, --expert-radius-mm 1e9 (the labels on every step of the move)
# After be-w10-r300 was confirmed and shipped as v8 (registered then, before its evaluations; LATER below: judged by
# the same rule against v7 and beside v8, but not a candidate here: a winner among them needs a fresh plan of its own):
#   RUN be-w10-r150: SEED 444, E 10, --expert-radius-mm 150 (300 helped, 1000 did not: a narrower reach)
#   RUN be-w10-r300-s2: SEED 445, E 10, --expert-radius-mm 300 (v8's recipe, another seed: is its face figure the seed's?)
# Then (session 19, registered before they trained; LATER as well): v8's recipe with the face cost raised, since the
# face figure is the one v8 misses by most and the weight-30 expert gave it back:
#   RUN be-w10-r300-f30: SEED 446, E 10, --expert-radius-mm 300, --face-weight 30
#   RUN be-w10-r300-f100: SEED 447, E 10, --expert-radius-mm 300, --face-weight 100
# Then (session 19, after those two: the face cost bought its figure back at speed, 16.7 -> 10 -> 5.1 mm, 2.01 -> 2.11
# -> 2.20 x bound), v8 itself fine-tuned the same way, in case a start that is already fast keeps more of its speed
# (same rule, against v7 and v8; LATER):
#   RUN be-v8-f100: SEED 448, E 10, --expert-radius-mm 300, --face-weight 100, --init-from boomd/data/policies/bptt-dh-preview-hil-v8.npz
#   RUN be-v8-f300: SEED 449, E 10, --expert-radius-mm 300, --face-weight 300, --init-from boomd/data/policies/bptt-dh-preview-hil-v8.npz
# Then (session 19, after those: be-v8-f100 kept v8's speed best, 2.05, and the face at 4.4 mm, but its from-home error
# rose to 0.045 / 0.066 mm): the same fine-tune shorter, so it drifts less from v8's accuracy (same rule; LATER):
#   RUN be-v8-f100-i500: SEED 450, as be-v8-f100 with --iterations 500 --eval-every 250
#   RUN be-v8-f100-i750: SEED 451, as be-v8-f100 with --iterations 750 --eval-every 250
# Then (session 20, registered before they trained; same rule, against v7 and v8; LATER): every run that moved the face
# figure below v8's was slower. Traced, v8's worst overshoots (held-out T010, T029 behind the limit layer) come on long moves
# (3-4 m to go), the bit swung 15-60 mm forward at full rate in the first seconds; a margin behind the seek's face plane
# while far off (`learn.bptt --face-margin-weight W --face-margin-mm M`, tapering as 0.1 x the distance along the face),
# beside v8's face weight 10, so the plane itself is left alone by the swing:
#   RUN be-v8-m25: SEED 452, as be-v8-f100 with --face-weight 10 --face-margin-weight 10 --face-margin-mm 25 --iterations 1000 --eval-every 250
#   RUN be-v8-m50: SEED 453, as be-v8-m25 with --face-margin-mm 50
# Then (session 21, registered before they trained; same rule, against v7 and v8; LATER): the face costs (on the plane,
# or a margin) made every run slower, yet through HIL the daemon's keep-out holds v8 behind the face at its speed
# (215.7 steps with it, 215.4 without). So the guard's own output as labels (`learn.bptt --keep-out-weight W`: per step,
# W x the squared difference between the limit layer's rates and the daemon's keep-out of them, where it acts, on the
# rollouts' own states), beside v8's face weight 10:
#   RUN be-v8-k30: SEED 454, as be-v8-f100 with --face-weight 10 --keep-out-weight 30 --iterations 1000 --eval-every 250
#   RUN be-v8-k100: SEED 455, as be-v8-k30 with --keep-out-weight 100
# Then (session 21, after those: faster, 1.96 x bound, but the face overshoots moved to other holes, T008's 40 mm in
# the first five cycles of a 6.6 m move, the joints ramping out of rest): in those cycles the slew limit cuts every
# request, and a clipped request gets no gradient, so neither the face cost nor the labels reach them. The limit
# layer's gradient straight through (`learn.bptt --limit-gradient straight-through`; the rates sent unchanged):
#   RUN be-v8-st: SEED 456, as be-v8-f100 with --face-weight 10 --limit-gradient straight-through --iterations 1000 --eval-every 250
#   RUN be-v8-st-k30: SEED 457, as be-v8-st with --keep-out-weight 30
# Then (session 21, after those: faster again, be-v8-st-k30 206.5 steps through HIL, but the face no better; traced,
# be-v8-st's T010 overshoot, 21.6 mm, comes in cycles 6-16 with most joints requested at full rate: tanh's outputs at
# +-1.00, whose derivative passes ~0.2 % of any cost's gradient): tanh's derivative floored in training
# (`learn.bptt --tanh-gradient-floor F`; the actor's outputs unchanged):
#   RUN be-v8-st-k30-tf10: SEED 458, as be-v8-st-k30 with --tanh-gradient-floor 0.1
#   RUN be-v8-st-k30-tf30: SEED 459, as be-v8-st-k30 with --tanh-gradient-floor 0.3
# Then (session 21, after those: the floor made everything worse): be-v8-st-k30's recipe is the fastest yet (206.5 steps
# through HIL, 1.94 x bound, from home within target) and a higher face weight bought v8's face back at some speed
# (be-v8-f100: 4.4 mm, 2.05 x): the two together, in case the speed pays for the face:
#   RUN be-v8-st-k30-f100: SEED 460, as be-v8-st-k30 with --face-weight 100
#   RUN be-v8-st-k30-f30: SEED 461, as be-v8-st-k30 with --face-weight 30
# For these, the rule above is judged against v8 as well (a ship needs both): below v8's HIL steps / bound and
# its keep-out-off face overshoot, the accuracy targets, from home as above; then a plan none has seen
# (`boomd plan sample --seed 1226 --holes 30`, drawn only after both are judged) beside v8 and resolved-rate.
# Decided before their evaluations ran: a run replaces v7 only if, through HIL on the held-out plan with the packaged
# output stage, its steps / bound and its face overshoot with the keep-out off both fall below v7's, the HIL accuracy
# targets hold, and from home (100 held-out holes, kinematic) ε stays ≤ 0.05 / 0.05 mm at ≤ 1.15 × the bound.
# The held-out plan has now judged several fine-tunes, so a winner is confirmed on a plan none has seen (decided
# before it was drawn): among the runs that meet the rule, the one with the lowest HIL steps / bound (keep-out on)
# is run through HIL on fresh-seed1225-n30.yaml (`boomd plan sample --seed 1225 --holes 30`, sequential), beside
# v7 and resolved-rate; it is confirmed if there too its steps / bound and its face overshoot with the keep-out
# off fall below v7's and the HIL accuracy targets hold (the daemon ALIGNED at precision on every hole).
#   results/funnel/make.sh --confirm        those runs (the page names the winner; it refuses before every run is judged)
#   results/funnel/make.sh --confirm2       sessions 19-21's round: its winner beside v8 and resolved-rate on seed 1226's plan
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
D=results/funnel
PLAN=$D/sampled-seed8086-n60.yaml
HELDOUT=results/hil/heldout-seed606-n30.yaml
V7=policies/alt/bptt-dh-preview-hil-v7.npz  # the policy these runs start from (shipped when they were made), by path
LATER="be-w10-r150 be-w10-r300-s2 be-w10-r300-f30 be-w10-r300-f100 be-v8-f100 be-v8-f300 be-v8-f100-i500 be-v8-f100-i750 be-v8-m25 be-v8-m50 be-v8-k30 be-v8-k100 be-v8-st be-v8-st-k30 be-v8-st-k30-tf10 be-v8-st-k30-tf30 be-v8-st-k30-f100 be-v8-st-k30-f30"
ROUND2="be-w10-r300-f30 be-w10-r300-f100 be-v8-f100 be-v8-f300 be-v8-f100-i500 be-v8-f100-i750 be-v8-m25 be-v8-m50 be-v8-k30 be-v8-k100 be-v8-st be-v8-st-k30 be-v8-st-k30-tf10 be-v8-st-k30-tf30 be-v8-st-k30-f100 be-v8-st-k30-f30"  # judged against v8 too (sessions 19-21's rule above)
RUNS=${RUNS:-"bu-w30-f10-n05 bu-w60-f10-n05 bu-w30-f10-n025 be-w10-r300 be-w30-r300 be-w10-r1000 be-w10-rall $LATER"}
if [ "${1:-}" = "--rerun" ]; then
  # STAGES: which evaluations to rerun (default all), RERUN: of which policies (default v7, by path, and every run).
  STAGES=${STAGES:-"limited home hil-true hil-false"}
  for stage in $STAGES; do
    case $stage in limited|home|hil-true|hil-false) ;; *) echo "STAGES: unknown stage $stage (limited, home, hil-true, hil-false)" >&2; exit 2 ;; esac
  done
  export OMP_NUM_THREADS=1
  mkdir -p $D/eval $D/policies $D/training
  case " $STAGES " in *" limited "*)
    $PY -m boomd eval --plan $PLAN --controller resolved-rate --start sequential --backend limited --quiet --json $D/eval/resolved-rate-limited.json > /dev/null ;;
  esac
  for r in ${RERUN:-v7 $RUNS}; do
    if [ $r = v7 ]; then
      spec=policy:$V7
    else
      if [ -f $D/policies/$r.npz ]; then
        :  # exported already (a second export differs only in its time stamp; remove the file to export again)
      elif [ -f runs/time/$r/run.json ]; then  # a finished run (one still training has no run.json)
        $PY -m boomd export runs/time/$r --out $D/policies/$r.npz > /dev/null
        cp runs/time/$r/log.csv $D/training/$r-log.csv
        cp runs/time/$r/run.json $D/training/$r-run.json
      else
        echo "$r: neither a finished runs/time/$r nor $D/policies/$r.npz; skipped" >&2
        continue
      fi
      spec=policy:$D/policies/$r.npz
    fi
    for stage in $STAGES; do
      case $stage in
        limited) $PY -m boomd eval --plan $PLAN --controller $spec --start sequential --backend limited --quiet --json $D/eval/$r-limited.json > /dev/null ;;
        home) $PY -m boomd eval --plan policies/heldout-seed31415-n100.yaml --controller $spec --start home --quiet --json $D/eval/$r-home100.json > /dev/null ;;
        hil-true|hil-false) ko=${stage#hil-}
          $PY -m boomd demo --plan $HELDOUT --controller $spec --set output.keep_out=$ko --log-dir /tmp/funnel-$r-$ko \
              --json $D/eval/$r-hil-keepout-$ko.json --quiet > /dev/null ;;
      esac
    done
  done
fi
FRESH=$D/fresh-seed1225-n30.yaml
FRESH2=$D/fresh-seed1226-n30.yaml
V8=boomd/data/policies/bptt-dh-preview-hil-v8.npz  # sessions 19-21's round is judged against v8, by path
page() {  # the page, from the JSON files here; it writes $D/eval/winner (the run to confirm) once every run is judged
LATER="$LATER" ROUND2="$ROUND2" $PY - "$D" "$V7" $RUNS <<'PYEOF' > $D/README.md.new

import json
import os
import sys
from pathlib import Path

import numpy as np

from boomd.controllers import make_controller
from boomd.evaluate import make_backend, run_hole
from boomd.kinematics import forward, jacobian
from boomd.model import load_model
from boomd.plans import load_plan
from sim_bridge.hil_report import KINEMATIC_TARGETS, TARGETS, paired_difference, with_ratio

D, V7, runs = Path(sys.argv[1]), "policy:" + sys.argv[2], sys.argv[3:]
later = set(os.environ.get("LATER", "").split())  # registered after the confirmation: judged, never the winner here
round2 = os.environ.get("ROUND2", "").split()  # registered after v8 shipped, to be judged against v8 as well
model = load_model(None)
plan = load_plan(str(D / "sampled-seed8086-n60.yaml"), model)
load = lambda p: json.loads(Path(p).read_text())  # noqa: E731
v7, rr = load(D / "eval/v7-limited.json"), load(D / "eval/resolved-rate-limited.json")


controllers, traces = {}, {}


def run(spec, hole_id, start_q):
    """(hole, trace) of one seek behind the limit layer, run once per controller and hole for both tables."""
    if (spec, hole_id) not in traces:
        hole = next(h for h in plan.holes if h.id == hole_id)
        controller = controllers.setdefault(spec, make_controller(spec, model))
        traces[spec, hole_id] = hole, run_hole(model, controller, make_backend("limited", model), hole, np.array(start_q), 600)[2]
    return traces[spec, hole_id]


def trace(spec, hole_id, start_q):
    hole, tr = run(spec, hole_id, start_q)
    cur, pre = np.asarray(tr["current_mm"]), np.asarray(tr["preview_mm"])
    toe = next((t for t in range(len(pre)) if pre[t] < 20.0), None)
    collar = next((t for t in range(len(cur)) if cur[t] < 20.0), None)
    if toe is None:
        return toe, None, collar, None, None
    tip = forward(model, tr["q"][toe]).tip_mm
    return toe, float(cur[toe]), collar, float(hole.collar_mm[0] - tip[0]), float(np.linalg.norm(tip[1:] - hole.collar_mm[1:]))


def steps(h):
    return h["steps_to_align"] if h["steps_to_align"] is not None else 600


print("# v7's slow moves, the funnel cost, and resolved-rate's rates near the hole\n")
print("Generated by `results/funnel/make.sh` from the JSON files in `eval/` (and traces rerun from the committed policy); no figure is typed.")
print("Every HIL run with the keep-out on (here and on the fresh plan) was rerun with the keep-out of session 19 (each joint's own worst")
print("gain, coasting on the valves' modelled flow: docs/precision.md); the judgements of earlier sessions were made on the earlier")
print("keep-out's runs (in this page's git history).\n")
print("Plan `sampled-seed8086-n60.yaml`: 60 targets drawn from the training distribution (not a held-out plan), each seek from")
print("where the last ended, behind the packaged limit layer (`boomd eval --backend limited`: no valves, no finish stage).\n")
slow = [(a, b) for a, b in zip(v7["holes"], rr["holes"]) if steps(a) > 1.5 * steps(b)]
print(f"v7 takes more than 1.5 × resolved-rate's steps to align on {len(slow)} of {len(v7['holes'])} moves. On each: the step at")
print("which the toe (preview) error first falls under 20 mm, the collar error at that step, and the step at which the collar")
print("error does.\n")
print("| hole | bound steps | v7 steps | resolved-rate steps | v7: toe < 20 mm at | collar then mm | bit behind the collar's x then mm | from the collar along the face then mm | collar < 20 mm at |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
late = sliding = 0
for a, b in slow:
    toe, collar_then, collar, behind, along = trace(V7, a["id"], a["start_q"])
    late += collar_then is not None and collar_then > 100.0
    sliding += collar_then is not None and collar_then > 100.0 and abs(behind) < 20.0
    fmt = lambda x: "-" if x is None else f"{x:.0f}"  # noqa: E731
    print(f"| {a['id']} | {a['time_optimal_steps']} | {steps(a)} | {steps(b)} | {toe} | {fmt(collar_then)} | "
          f"{fmt(behind)} | {fmt(along)} | {collar} |")
print(f"\nOn {late} of these {len(slow)} the toe error is under 20 mm while the collar is still more than 100 mm away (the feed")
print(f"pivoted about the toe, off the hole's axis), and on {sliding} of those the bit is then within 20 mm of the collar's x")
print("(a negative figure: in front of it): the bit reaches the collar's depth early and the collar is closed along the face")
print("after. `--funnel-weight` costs the bit being nearer the collar's x than `--funnel-slope` × its distance from the")
print("collar along the face, so that it comes in on a cone around the collar instead.\n")



def last_300(spec, hole_id, start_q):
    """Over the last 300 mm of collar error (first step under 300 mm to first under 20 mm): its steps and each
    joint's share of the bit's motion toward the collar (J·Δq projected on the direction to the collar), in mm."""
    hole, tr = run(spec, hole_id, start_q)
    cur, q = np.asarray(tr["current_mm"]), np.asarray(tr["q"])
    t0 = next((t for t in range(len(cur)) if cur[t] < 300.0), None)
    t1 = next((t for t in range(len(cur)) if cur[t] < 20.0), None)
    if t0 is None or t1 is None:
        return None, None
    toward = np.zeros(model.n_joints)
    for t in range(t0, t1):
        to_collar = hole.collar_mm - forward(model, q[t]).tip_mm
        toward += (jacobian(model, q[t], 0.0)[:3] * (q[t + 1] - q[t])[None, :]).T @ (to_collar / np.linalg.norm(to_collar))
    return t1 - t0, toward


print("Which joints close the last 300 mm of collar error on those moves: each joint's motion of the bit toward the collar")
print("(+) or away from it (−), summed over the steps from the first under 300 mm to the first under 20 mm, in mm; the")
print("net is what the joints together closed.\n")
print("| hole | controller | steps | toward the collar mm (the joints that moved it so) | away mm (the joints that moved it so) | net mm |")
print("|---|---|---:|---|---|---:|")
gross_ratio, gross_rate = {}, {}
names = [n for n in model.joint_names]
for a, b in slow:
    for spec, h in ((V7, a), ("resolved-rate", b)):
        n, toward = last_300(spec, a["id"], h["start_q"])
        if n is None:
            continue
        pos, neg = toward[toward > 0].sum(), -toward[toward < 0].sum()
        gross_ratio.setdefault(spec, []).append((pos + neg) / max(pos - neg, 1e-9))
        gross_rate.setdefault(spec, []).append((pos + neg) / n)
        top = lambda sign: ", ".join(f"{names[j]} {toward[j]:+.0f}" for j in np.argsort(-sign * toward)[:3] if sign * toward[j] > 5)  # noqa: E731
        print(f"| {a['id']} | {'v7' if spec == V7 else '`' + spec + '`'} | {n} | {pos:.0f} ({top(1)}) | {neg:.0f} ({top(-1)}) | {pos - neg:.0f} |")
ratio = {k: float(np.median(v)) for k, v in gross_ratio.items()}
rate = {k: float(np.median(v)) for k, v in gross_rate.items()}
print(f"\nMedians over these moves: the joints' gross motion (toward + away) over the net, v7 {ratio[V7]:.1f}, "
      f"resolved-rate {ratio['resolved-rate']:.1f}; the gross motion per step, v7 {rate[V7]:.1f} mm, resolved-rate "
      f"{rate['resolved-rate']:.1f} mm. In the last 300 mm, where v7 is slow, its boom joints mostly carry the bit toward the collar")
print("while its feed joints carry it back, more of it cancelled than in resolved-rate's moves, and the bit's gross motion")
print("per step is smaller. These runs have no valves and no keep-out; the limit layer is the same for both controllers,")
print("and whether it cut v7's requests there is not measured here.\n")
print("`--expert resolved-rate` (runs be-*) goes at the same moves from the other side: within `--expert-radius-mm` of the")
print("collar (300 mm for the -r300 runs, 1000 for -r1000, every step for -rall) it costs, per step, the squared difference")
print("between the actor's requested rates and resolved-rate's task rates (its null-space push off) at the posture the actor")
print("sees, on the rollouts' own states (DAgger's labels, not")
print("recorded moves: the bi-* runs of results/time-cost imitated whole recorded moves and got slower). The other costs")
print("stay, so the actor trades the labels against time, the face and smoothness.\n")

print("| policy | plan, backend | steps to align | steps / bound | moves > 1.5 × resolved-rate | ε_current / ε_preview mm | face overshoot max mm |")
print("|---|---|---:|---:|---:|---|---:|")


def row(name, where, result, against=None):
    s = result["summary"]
    n = "-" if against is None else str(sum(steps(a) > 1.5 * steps(b) for a, b in zip(result["holes"], against["holes"])))
    print(f"| {name} | {where} | {s['steps_to_align_mean']:.1f} | {s['steps_ratio_to_bound_mean']:.2f} | {n} | "
          f"{s['eps_current_mm']:.3g} / {s['eps_preview_mm']:.3g} | {s['face_overshoot_mm_max']:.3g} |")


row("v7 (shipped then)", "sampled 60, limited", v7, rr)
row("resolved-rate", "sampled 60, limited", rr)
for r in runs:
    if (D / f"eval/{r}-limited.json").exists():
        row(r, "sampled 60, limited", load(D / f"eval/{r}-limited.json"), rr)
hil = {"v7 (shipped then)": tuple(str(D / f"eval/v7-{k}.json") for k in ("hil-keepout-true", "hil-keepout-false", "home100"))}
for r in runs:
    hil[r] = tuple(str(D / f"eval/{r}-{k}.json") for k in ("hil-keepout-true", "hil-keepout-false", "home100"))
for name, (on, off, home) in hil.items():
    if all(Path(p).exists() for p in (on, off, home)):
        row(name, "held-out 30, HIL, keep-out on", load(on))
        row(name, "held-out 30, HIL, keep-out off", load(off))
        row(name, "held-out 100 from home, kinematic", load(home))
print()


def hil_accurate(result):
    """The precision issue's HIL accuracy targets (sim_bridge.hil_report.TARGETS), the daemon ALIGNED on every hole."""
    s, t = result["summary"], TARGETS
    return (s["eps_current_mm"] <= t["eps_current_mm"] and s["eps_preview_mm"] <= t["eps_preview_mm"]
            and max(s["eps_current_mm_max"], s["eps_preview_mm_max"]) <= t["worst_mm"] and all(h["daemon_aligned"] for h in result["holes"]))


def paired(result, base, what):
    diff = paired_difference(with_ratio(result), with_ratio(base), "ratio")
    if diff is None:
        return f" No hole aligned by both, so no per-hole {what}."
    verdict = "holds 0: this plan cannot tell the two apart" if diff[1] <= 0.0 <= diff[2] else "excludes 0"
    return (f" Per hole, {what}: {diff[0]:+.2f} [{diff[1]:+.2f}, {diff[2]:+.2f}] (mean, 95 % bootstrap interval, {diff[3]} holes; "
            f"it {verdict}).")


v7_on, v7_off = load(hil["v7 (shipped then)"][0]), load(hil["v7 (shipped then)"][1])
base_on, base_off = v7_on["summary"], v7_off["summary"]
v8_on, v8_off = (load(D / f"eval/be-w10-r300-hil-keepout-{k}.json") for k in ("true", "false"))  # v8 is be-w10-r300
winners, winners2, judged = {}, {}, True  # the runs that meet the rule (their HIL steps / bound); whether every run has its evaluations
for r in runs:
    paths = hil[r]
    if not all(Path(p).exists() for p in paths):
        judged = judged and r in later
        continue
    on_all, off, home = (load(p) for p in paths)
    on, off, home = on_all["summary"], off["summary"], home["summary"]
    k = KINEMATIC_TARGETS  # the precision issue's (sim_bridge.hil_report)
    checks = {  # each named by how it fails
        "HIL steps / bound not below v7's": on["steps_ratio_to_bound_mean"] < base_on["steps_ratio_to_bound_mean"],
        "face overshoot (keep-out off) not below v7's": off["face_overshoot_mm_max"] < base_off["face_overshoot_mm_max"],
        "HIL accuracy targets missed": hil_accurate(on_all),
        "from home targets missed": home["eps_current_mm"] <= k["eps_current_mm"] and home["eps_preview_mm"] <= k["eps_preview_mm"]
        and home["aligned_fraction"] >= k["aligned_fraction"] and home["steps_ratio_to_bound_mean"] <= k["steps_ratio_to_bound_mean"],
    }
    failed = [k for k, ok in checks.items() if not ok]
    print(f"- {r}, against v7: HIL steps / bound {base_on['steps_ratio_to_bound_mean']:.2f} → {on['steps_ratio_to_bound_mean']:.2f}, "
          f"face overshoot with the keep-out off {base_off['face_overshoot_mm_max']:.3g} → {off['face_overshoot_mm_max']:.3g} mm, "
          f"from home {home['eps_current_mm']:.3g} / {home['eps_preview_mm']:.3g} mm at {home['steps_ratio_to_bound_mean']:.2f} × bound."
          + paired(on_all, v7_on, "its HIL steps / bound minus v7's")
          + " The rule set before its evaluations ran is " + ("met." if not failed else "not met (" + "; ".join(failed) + ").")
          + (f" Registered after be-w10-r300 was shipped as v8: against v8, HIL steps / bound {v8_on['summary']['steps_ratio_to_bound_mean']:.2f}"
             f" → {on['steps_ratio_to_bound_mean']:.2f}, face overshoot with the keep-out off {v8_off['summary']['face_overshoot_mm_max']:.3g}"
             f" → {off['face_overshoot_mm_max']:.3g} mm." + paired(on_all, v8_on, "its HIL steps / bound minus v8's")
             + " Not a candidate on this page (its fresh plan has judged v8)." if r in later else ""))
    if not failed and r not in later:
        winners[r] = on["steps_ratio_to_bound_mean"]
    if r in round2:
        beats_v8 = {"HIL steps / bound not below v8's": on["steps_ratio_to_bound_mean"] < v8_on["summary"]["steps_ratio_to_bound_mean"],
                    "face overshoot (keep-out off) not below v8's": off["face_overshoot_mm_max"] < v8_off["summary"]["face_overshoot_mm_max"]}
        failed2 = failed + [k for k, ok in beats_v8.items() if not ok]
        print(f"  Session 19's rule for {r} (the rule above against v7 and against v8): "
              + ("met; the next step is a plan none has seen (seed 1226)." if not failed2 else "not met (" + "; ".join(failed2) + ")."))
        if not failed2:
            winners2[r] = on["steps_ratio_to_bound_mean"]

round2 = [r for r in round2 if r in hil]  # those of this page's RUNS
if round2 and all(all(Path(p).exists() for p in hil[r]) for r in round2):
    print("\nSessions 19-21's runs: " + (f"{', '.join(winners2)} {'meets' if len(winners2) == 1 else 'meet'} the rule against v7 and v8 (lowest HIL steps / bound: "
          f"{min(winners2, key=winners2.get)}), to be confirmed on a fresh plan." if winners2 else "none meets the rule against v7 and v8; v8 stays shipped."))
print()
fresh = D / "fresh"
pick = min(winners, key=winners.get) if winners and judged else None
(D / "eval/winner").write_text(pick + "\n" if pick else "")
if not judged:
    print("Not every run registered in make.sh has its evaluations yet; the winner is named once they all have.")
elif pick is None:
    print("No run meets the rule; v7 stays shipped.")
else:
    print(f"Runs that meet the rule: {', '.join(winners)}; the lowest HIL steps / bound among them: {pick}, the one to confirm on a "
          "fresh plan (`make.sh --confirm`).\n")


def confirmation(fresh, plan_text, base_name, base_label, base_word, pick):
    """The fresh-plan runs of `pick` beside the policy it must beat (`base_name`, the file's stem) and
    resolved-rate, and whether they confirm it: its steps / bound and face overshoot (keep-out off) below
    the base's, the HIL accuracy targets held."""
    ran = (fresh / "candidate").read_text().strip() if (fresh / "candidate").exists() else None
    if ran is not None and ran != pick:
        print(f"The fresh-plan runs in {fresh.name}/ are of {ran}, not {pick}.\n")
        return
    if ran is None:
        return
    print(f"## Confirmation of {pick} on a fresh plan\n")
    print(plan_text + "\n")
    print("| controller | keep-out | steps to align | steps / bound | ε_current / ε_preview mm | worst mm | ALIGNED (daemon) | face overshoot max mm |")
    print("|---|---|---:|---:|---|---:|---:|---:|")
    got = {}
    for name, label in ((base_name, base_label), (pick, pick), ("resolved-rate", "resolved-rate")):
        for ko in ("true", "false"):
            res = load(fresh / f"{name}-keepout-{ko}.json")
            got[name, ko] = res
            s = res["summary"]
            aligned = sum(h["daemon_aligned"] for h in res["holes"])
            print(f"| {label} | {'on' if ko == 'true' else 'off'} | {s['steps_to_align_mean']:.1f} | {s['steps_ratio_to_bound_mean']:.2f} | "
                  f"{s['eps_current_mm']:.3g} / {s['eps_preview_mm']:.3g} | {max(s['eps_current_mm_max'], s['eps_preview_mm_max']):.3g} | "
                  f"{aligned}/{len(res['holes'])} | {s['face_overshoot_mm_max']:.3g} |")
    c_on, c_off = got[pick, "true"], got[pick, "false"]
    b_on, b_off = got[base_name, "true"], got[base_name, "false"]
    checks = {
        f"steps / bound not below {base_word}'s": c_on["summary"]["steps_ratio_to_bound_mean"] < b_on["summary"]["steps_ratio_to_bound_mean"],
        f"face overshoot (keep-out off) not below {base_word}'s": c_off["summary"]["face_overshoot_mm_max"] < b_off["summary"]["face_overshoot_mm_max"],
        "HIL accuracy targets missed": hil_accurate(c_on),
    }
    failed = [k for k, ok in checks.items() if not ok]
    print("\n" + paired(c_on, b_on, f"{pick}'s steps / bound minus {base_word}'s (keep-out on)").strip() + " " + (
        f"Confirmed: {pick} is the candidate to replace {base_word} (shipping is its own step: the policy file, the model card, "
        "results/hil regenerated)." if not failed else f"Not confirmed ({'; '.join(failed)}); {base_word} stays shipped."))
    from boomd.policy import read_policy_file, resolve_policy_path
    shipped = read_policy_file(resolve_policy_path("default"))[1]["weights_sha256"]
    if not failed and shipped == read_policy_file(D / f"policies/{pick}.npz")[1]["weights_sha256"]:
        print(f"\n{pick}'s weights are the shipped policy's now (`policy:default`, `{resolve_policy_path('default').name}`).")
    print()


if pick is not None:
    confirmation(fresh, "`fresh-seed1225-n30.yaml` (`boomd plan sample --seed 1225 --holes 30`), drawn after the rule above was written and\n"
                 "seen by no earlier comparison; each seek from where the last ended, HIL with the packaged output stage.",
                 Path(V7.split(":", 1)[1]).stem, "v7 (shipped then)", "v7", pick)
pick2 = min(winners2, key=winners2.get) if winners2 and round2 and all(all(Path(p).exists() for p in hil[r]) for r in round2) else None
(D / "eval/winner2").write_text(pick2 + "\n" if pick2 else "")
if pick2 is not None:
    confirmation(D / "fresh2", "`fresh-seed1226-n30.yaml` (`boomd plan sample --seed 1226 --holes 30`, `make.sh --confirm2`), drawn after "
                 f"{pick2} was judged on the held-out plan and seen by no earlier comparison; each seek from where the last ended, "
                 "HIL with the packaged output stage, beside v8 (by its file).", "bptt-dh-preview-hil-v8", "v8", "v8", pick2)
PYEOF
mv $D/README.md.new $D/README.md
}
page
confirm() {  # FLAG WINNER_FILE FRESH_DIR PLAN SEED BASE_POLICY: the winner beside BASE_POLICY and resolved-rate on a fresh plan
  local flag=$1 winner=$2 fresh=$3 plan=$4 seed=$5 base=$6
  [ -s $winner ] || { echo "$flag: no winner yet (every registered run judged, one meeting the rule): see $D/README.md" >&2; exit 1; }
  pick=$(cat $winner)
  export OMP_NUM_THREADS=1
  mkdir -p $fresh
  [ -f $plan ] || $PY -m boomd plan sample --seed $seed --holes 30 --out $plan > /dev/null
  for c in policy:$base policy:$D/policies/$pick.npz resolved-rate; do
    name=$(basename "${c#policy:}" .npz)
    for ko in ${KO:-true false}; do  # KO=true: only the keep-out-on runs
      $PY -m boomd demo --plan $plan --controller $c --set output.keep_out=$ko --log-dir /tmp/funnel-$(basename $fresh)-$name-$ko \
          --json $fresh/$name-keepout-$ko.json --quiet > /dev/null
    done
  done
  echo "$pick" > $fresh/candidate  # after its runs: the JSONs beside it are this candidate's
  page
}
case "${1:-}" in
  --confirm) confirm --confirm $D/eval/winner $D/fresh $FRESH 1225 $V7 ;;
  --confirm2) confirm --confirm2 $D/eval/winner2 $D/fresh2 $FRESH2 1226 $V8 ;;  # sessions 19-21's round: its winner against v8
esac
echo "wrote $D/README.md" >&2
