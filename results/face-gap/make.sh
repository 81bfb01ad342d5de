#!/usr/bin/env bash
# The face-gap observation (the precision issue): v6 (the policy shipped then) fine-tuned with the bit's
# distance behind the seek's face plane in its observation (learn.bptt --face-observation), at rising
# face weights, then with the cost on requests into range ends (--range-push-weight). Not shipped:
# a measured step (results/face-gap/README.md).
#
# Training (each ~6 min on one torch thread; from the repository root, in this order; each run's
# init_from names /tmp/pol/<run>.npz, the export of the run before, the same weights as policies/ here):
#   python -m learn.bptt --out runs/bptt-hil-f1 --seed 15 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --face-observation --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 2.0 --sequential-fraction 0.8 --distance-weight 30 --init-from policies/alt/bptt-dh-preview-hil-v6.npz --eval-every 500
#   python -m learn.bptt --out runs/bptt-hil-f2 --seed 16 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --face-observation --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 10.0 --sequential-fraction 0.8 --distance-weight 30 --init-from results/face-gap/policies/bptt-hil-f1.npz --eval-every 500
#   python -m learn.bptt --out runs/bptt-hil-f3 --seed 17 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --face-observation --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 40.0 --sequential-fraction 0.8 --distance-weight 30 --init-from results/face-gap/policies/bptt-hil-f2.npz --eval-every 500
#   python -m learn.bptt --out runs/bptt-hil-f4 --seed 18 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --face-observation --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 40.0 --sequential-fraction 0.8 --distance-weight 30 --range-weight 0.2 --range-push-weight 1.0 --init-from results/face-gap/policies/bptt-hil-f3.npz --eval-every 500
#   python -m learn.bptt --out runs/bptt-hil-f6 --seed 20 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --face-observation --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 40.0 --sequential-fraction 0.8 --distance-weight 30 --range-weight 0.2 --range-push-weight 1.0 --short-reach-fraction 0.2 --init-from results/face-gap/policies/bptt-hil-f4.npz --eval-every 500
#   python -m learn.bptt --out runs/bptt-hil-f5 --seed 19 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --face-observation --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 10.0 --sequential-fraction 0.8 --distance-weight 30 --range-weight 0.2 --range-push-weight 1.0 --init-from policies/alt/bptt-dh-preview-hil-v6.npz --eval-every 500
#
# make.sh          export the runs (EVAL_RUNS: only these, default all), evaluate each (kinematic `boomd eval`: the 30-hole held-out plan
#                  sequential and from home, the 100-hole plan from home; the HIL demo, packaged output
#                  stage, lock step, with the keep-out on and off) and write README.md
# make.sh --table  only rewrite README.md from the committed JSON files
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
D=results/face-gap
PLAN=results/hil/heldout-seed606-n30.yaml
RUNS="f1 f2 f3 f4 f6 f5"
if [ "${1:-}" != "--table" ]; then
  export OMP_NUM_THREADS=1
  mkdir -p $D/policies $D/training $D/eval
  for r in ${EVAL_RUNS:-$RUNS}; do
    if [ -d runs/bptt-hil-$r ]; then  # else the committed policy file (the run's directory stays on its machine)
      $PY -m boomd export runs/bptt-hil-$r --out $D/policies/bptt-hil-$r.npz > /dev/null
      cp runs/bptt-hil-$r/log.csv $D/training/$r-log.csv
      cp runs/bptt-hil-$r/run.json $D/training/$r-run.json
    fi
    spec=policy:$D/policies/bptt-hil-$r.npz
    if [ "${ONLY:-}" != hil ]; then  # ONLY=hil: the HIL demos alone (what the daemon's finish stage changes)
      for start in sequential home; do
        $PY -m boomd eval --plan $PLAN --controller $spec --start $start --quiet --json $D/eval/$r-$start.json > /dev/null
      done
      $PY -m boomd eval --plan policies/heldout-seed31415-n100.yaml --controller $spec --start home --quiet --json $D/eval/$r-home100.json > /dev/null
      $PY -m boomd eval --plan $PLAN --controller $spec --start sequential --backend limited --quiet --json $D/eval/$r-limited.json > /dev/null
    fi
    for ko in true false; do
      $PY -m boomd demo --plan $PLAN --controller $spec --set output.keep_out=$ko --log-dir /tmp/face-gap-$r-$ko \
          --json $D/eval/$r-hil-keepout-$ko.json --quiet > /dev/null
    done
  done
  # v6 and resolved-rate behind the limit layer too (their HIL rows: results/time-cost/eval, results/hil)
  [ "${ONLY:-}" = hil ] || $PY -m boomd eval --plan $PLAN --controller policy:policies/alt/bptt-dh-preview-hil-v6.npz --start sequential --backend limited --quiet --json $D/eval/v6-limited.json > /dev/null
  [ "${ONLY:-}" = hil ] || $PY -m boomd eval --plan $PLAN --controller resolved-rate --start sequential --backend limited --quiet --json $D/eval/resolved-rate-limited.json > /dev/null
fi
$PY - "$D" $RUNS <<'PYEOF' > $D/README.md
import json, sys
from pathlib import Path

d, runs = Path(sys.argv[1]), sys.argv[2:]
load = lambda p: json.loads(Path(p).read_text())  # noqa: E731
rows = {"v6": {"run": "policies/training/hil-v6/run.json", "sequential": "results/face-trade/v6-sequential.json",
               "home": "results/face-trade/v6-home.json", "home100": "policies/eval/v6-heldout-seed31415-home.json",
               "on": "results/time-cost/eval/v6-hil-keepout-true.json", "off": "results/time-cost/eval/v6-hil-keepout-false.json",
               "limited": d / "eval/v6-limited.json"}}
for r in runs:
    rows[r] = {"run": d / f"training/{r}-run.json", "sequential": d / f"eval/{r}-sequential.json",
               "home": d / f"eval/{r}-home.json", "home100": d / f"eval/{r}-home100.json",
               "on": d / f"eval/{r}-hil-keepout-true.json", "off": d / f"eval/{r}-hil-keepout-false.json",
               "limited": d / f"eval/{r}-limited.json"}


def face(r):
    f = [h["face_overshoot_mm"] for h in r["holes"]]
    return max(f), sum(x > 0.5 for x in f)


def short(r):
    out = [f"{x['id']} ({max(x['current_mm'], x['preview_mm']):.1f} mm)" for x in r["holes"]
           if max(x["current_mm"], x["preview_mm"]) > 0.5]
    return ", ".join(out) or "none"


def missed(h):
    out = [f"{x['id']} ({max(x['current_mm'], x['preview_mm']):.1f} mm)" for x in h["holes"] if not x["daemon_aligned"]]
    return ", ".join(out) or "none"


print("# The face-gap observation (the precision issue)\n")
print("Generated by `results/face-gap/make.sh` from the JSON files here (`--table`: this page only); no figure is typed.\n")
print("A policy is asked to keep the bit behind the face plane until the collar is reached: x = the collar's x, or the")
print("bit's x when the seek began if it began past that (`boomd.task.face_plane_x_mm`). Where the seek began is in no")
print("part of the paper's observation, so a policy cannot tell how far it may advance. Here v6 (the policy shipped then) is")
print("fine-tuned with that gap in its observation (`--face-observation`: the gap in m and clip(100·gap); the new")
print("inputs start at zero weight, so the first step is v6 itself), at rising face weights (f1 2, f2 10, f3 40), then")
print("with the cost on requests into range ends (f4, `--range-push-weight`), then with a fifth of the training targets at")
print("the short end of the reach (f6, `--short-reach-fraction 0.2`); f5 is v6 fine-tuned at once with face weight 10 and the")
print("range costs. Everything else is v6's own training command (make.sh lists them). None is shipped (below).\n")
print("Plans: `results/hil/heldout-seed606-n30.yaml` (30 held-out holes) and `policies/heldout-seed31415-n100.yaml`")
print("(100, from home). HIL: `boomd demo`, the packaged output stage (finish stage, compensation), lock step, with the")
print("keep-out on and off (`--set output.keep_out=false`: the policy alone at the face).\n")
print("| policy | face weight | range push | kinematic sequential: steps | × bound | face max mm | holes over 0.5 mm | "
      "from home (100): ε mm | × bound | face max mm | HIL keep-out on: steps | × bound | face max mm | ALIGNED (daemon) | "
      "HIL keep-out off: steps | face max mm | holes over 0.5 mm | ALIGNED | behind the limit layer: holes ending over 0.5 mm |")
print("|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---|---:|---:|---:|---|---|")
for name, p in rows.items():
    cfg = load(p["run"])["config"]
    seq, h100, on, off = (load(p[k]) for k in ("sequential", "home100", "on", "off"))
    s, k, hon, hoff = seq["summary"], h100["summary"], on["summary"], off["summary"]
    fs, fk, fon, foff = face(seq), face(h100), face(on), face(off)
    print(f"| {name} | {cfg['face_weight']:g} | {cfg.get('range_push_weight', 0.0):g} | {s['steps_to_align_mean']:.1f} | "
          f"{s['steps_ratio_to_bound_mean']:.2f} | {fs[0]:.1f} | {fs[1]} | {k['eps_current_mm']:.3f} / {k['eps_preview_mm']:.3f} | "
          f"{k['steps_ratio_to_bound_mean']:.3f} | {fk[0]:.1f} | {hon['steps_to_align_mean']:.1f} | {hon['steps_ratio_to_bound_mean']:.2f} | "
          f"{fon[0]:.2f} | {sum(x['daemon_aligned'] for x in on['holes'])}/{len(on['holes'])}, missed: {missed(on)} | "
          f"{hoff['steps_to_align_mean']:.1f} | {foff[0]:.1f} | {foff[1]} | {sum(x['daemon_aligned'] for x in off['holes'])}/{len(off['holes'])} | "
          f"{short(load(p['limited']))} |")
rl = load(d / "eval/resolved-rate-limited.json")
print(f"\nBehind the limit layer (`boomd eval --backend limited`: the kinematic transition behind the packaged config's rate, "
      f"slew and braking, no valves, no finish stage; sequential), resolved-rate ends {short(rl)} over 0.5 mm.")
print("\nThe must-show these rows are held to (the precision issue): no hole's bit past the face plane by more than 0.5 mm,")
print("kinematic and HIL, with the keep-out on and off; every hole ALIGNED at precision in HIL; from home on the 100-hole")
print("plan ≤ 0.05 mm and ≤ 1.15× the bound.\n")

import numpy as np  # noqa: E402

from boomd.kinematics import forward  # noqa: E402
from boomd.model import load_model  # noqa: E402
from boomd.plans import load_plan  # noqa: E402

model = load_model()
names = list(rows)
kin = {n: face(load(rows[n]["sequential"]))[0] for n in names}
off = {n: face(load(rows[n]["off"]))[0] for n in names}
best_kin, best_off = min(runs, key=kin.get), min(runs, key=off.get)
misses = {n: [x for x in load(rows[n]["on"])["holes"] if not x["daemon_aligned"]] for n in names}
print("What it shows:\n")
print(f"- Seeing the gap, the policy keeps much closer to the face: the worst overshoot, kinematic from sequential starts,")
print(f"  falls from v6's {kin['v6']:.0f} mm to {kin[best_kin]:.1f} mm ({best_kin}), and in HIL without the keep-out from {off['v6']:.0f} mm")
print(f"  to {off[best_off]:.0f} mm ({best_off}), at about v6's speed. Not to 0.5 mm, and further through the valves than on the")
print("  kinematic model (their lag and dead time carry the boom on after a command turns), at this budget (2000 steps each).")
missed_by = sorted({x["id"] for n in runs for x in misses[n]})
if not missed_by:
    print(f"- With the keep-out on, every fine-tune here{'' if misses['v6'] else ' and v6'} aligns every hole in HIL at precision. Measured before the finish")
    print("  stage's reposition (boomd/controllers/finish.py; this page's history), every fine-tune missed T012, a hole at the")
    print("  short end of the reach that the approach ends with the telescope and the feed extension at their braking stops;")
    print("  that is why none was shipped then.")
if missed_by:
    print(f"- Every fine-tune misses {', '.join(missed_by)} in HIL (the keep-out on), which v6 aligns"
          + (f" ({', '.join(x['id'] for x in misses['v6'])} missed by v6)" if misses["v6"] else "") + ":")
plan = {h.id: h for h in load_plan("results/hil/heldout-seed606-n30.yaml", model).holes}
for hole_id in missed_by:
    hole = plan[hole_id]
    home_x = float(forward(model, model.home).tip_mm[0])
    print(f"  {hole_id} is a {hole.kind} hole with its collar at x = {hole.collar_mm[0]:.1f} mm, the boom's own reach at home "
          f"straight ahead being {home_x:.1f} mm: the telescope and the feed extension must sit at their lower ends,")
    print("  inside the limit layer's braking margin. Final postures there, % of each joint's range "
          f"({', '.join(model.joint_names)}):")
    final = {}
    for n in [*runs, "v6"]:
        h = next(x for x in load(rows[n]["on"])["holes"] if x["id"] == hole_id)
        final[n] = (np.array(h["final_q"]) - model.q_min) / (model.q_max - model.q_min) * 100
        print(f"  - {n}: {' '.join(f'{v:.1f}' for v in final[n])}; residual {max(h['current_mm'], h['preview_mm']):.2f} mm")
    rr = next(x for x in load("results/hil/resolved-rate-hil.json")["holes"] if x["id"] == hole_id)
    final["resolved-rate"] = (np.array(rr["final_q"]) - model.q_min) / (model.q_max - model.q_min) * 100
    print(f"  - resolved-rate: {' '.join(f'{v:.1f}' for v in final['resolved-rate'])}; residual "
          f"{max(rr['current_mm'], rr['preview_mm']):.2f} mm")
    tuned = np.array([final[n] for n in runs])
    j = int(np.argmax(np.abs(tuned.mean(0) - final["v6"])))
    print(f"  All end with the telescope and the feed extension at their lower ends; the fine-tunes differ from v6 most in")
    print(f"  {model.joint_names[j]} ({tuned[:, j].min():.0f}-{tuned[:, j].max():.0f} % of its range against v6's {final['v6'][j]:.0f} % and "
          f"resolved-rate's {final['resolved-rate'][j]:.0f} %), a posture family where the last millimetres along")
    print("  the feed need the parked prismatic joints or a large turn of the others, so the finish stage sends nothing.")
    v6_lim = next(x for x in load(rows["v6"]["limited"])["holes"] if x["id"] == hole_id)
    rr_lim = next(x for x in rl["holes"] if x["id"] == hole_id)
    print(f"  Behind the limit layer alone (`--backend limited`, no finish stage) v6 too ends it "
          f"{max(v6_lim['current_mm'], v6_lim['preview_mm']):.1f} mm off (resolved-rate "
          f"{max(rr_lim['current_mm'], rr_lim['preview_mm']):.2f} mm): in HIL the finish stage rescues v6's posture, not the fine-tunes'.")
    print("  v6's own success there is narrow (without the keep-out it misses it too), and every fine-tune here has lost it;")
    print("  the range costs (f4, f5) and the short-reach training targets (f6) have not brought it back.")
print("- None of these is shipped. The shipped v7 (policies/README.md) observes the gap too, fine-tuned with it on top of")
print("  the time cost (results/time-cost); `--face-observation`: the runtime supplies it for any policy file that asks for it.\n")
print("Training logs and run metadata: `training/` (`<run>-log.csv`, `<run>-run.json`). Policies: `policies/`. Evaluations: `eval/`.")
PYEOF
echo "wrote $D/README.md" >&2
