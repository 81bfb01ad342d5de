#!/usr/bin/env bash
# Regenerates policies/README.md (the model card) from the committed files; no figure is typed here.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
# The precision-term ablation, read from the two training logs at the same gradient step.
ablation=$($PY - <<'PYEOF'
import csv
def row(path, it):
    for r in csv.DictReader(open(path)):
        if r["iteration"] == str(it) and r["eval_current_mm"]:
            return float(r["eval_current_mm"]), float(r["eval_preview_mm"]), float(r["eval_current_mm_max"])
it = 1250
sep = row("policies/training/ablation-separate-precision-form-log.csv", it)
joint = row("policies/training/log.csv", it)
print(f"Precision term: with SPEC §12's separate logs (`--precision-form separate`, same seed, same domain randomisation; "
      f"log `policies/training/ablation-separate-precision-form-log.csv`, stopped early) the in-training evaluation after {it} "
      f"steps was ε_current {sep[0]:.1f} mm (worst {sep[2]:.0f} mm) with ε_preview {sep[1]:.2f} mm — toes exact, collars stalled; "
      f"the base run's (v1's) joint form at the same step: {joint[0]:.2f} / {joint[1]:.2f} mm (worst collar {joint[2]:.1f} mm). "
      "A single run each, so a direction, not a measured effect size.")
PYEOF
)
# Figures the notes compare, read from the JSONs (shipped v3 vs v2 and resolved-rate; HIL from results/hil/).
held=$($PY - <<'PYEOF'
import json
def s(path):
    return json.load(open(path))["summary"]
v6, v4, v3 = (s(f"policies/eval/{p}heldout-seed31415-home.json") for p in ("", "v4-", "v3-"))
h4, rr = s("results/hil/policy-default-hil.json"), s("results/hil/resolved-rate-hil.json")
print(f"kinematic, held-out plan from home: {v6['eps_current_mm']:.3g} / {v6['eps_preview_mm']:.3g} mm, {v6['steps_ratio_to_bound_mean']:.3g}× the bound "
      f"(v4 {v4['eps_current_mm']:.3g} / {v4['eps_preview_mm']:.3g} mm, {v4['steps_ratio_to_bound_mean']:.3g}×; v3 {v3['eps_current_mm']:.3g} / "
      f"{v3['eps_preview_mm']:.3g} mm, {v3['steps_ratio_to_bound_mean']:.3g}×); HIL on the 30-hole held-out plan (sequential, the packaged "
      f"output stage: finish stage, compensation, keep-out): {h4['eps_current_mm']:.3g} / {h4['eps_preview_mm']:.3g} mm, {100 * h4['aligned_fraction']:.0f} % within 10 mm, "
      f"{h4['steps_to_align_mean']:.0f} steps to align, against resolved-rate's {rr['eps_current_mm']:.3g} / {rr['eps_preview_mm']:.3g} mm, "
      f"{100 * rr['aligned_fraction']:.0f} %, {rr['steps_to_align_mean']:.0f} steps (same output stage; results/hil/README.md)")
PYEOF
)
V5=policies/alt/bptt-dh-preview-hil-v5.npz
V4=policies/alt/bptt-dh-preview-hil-v4.npz
V3=policies/alt/bptt-dh-preview-hil-v3.npz
V2=policies/alt/bptt-dh-preview-dr-st-v2.npz
V1=policies/alt/bptt-dh-preview-v1.npz
DSAC=$($PY -c 'from sim_bridge.hil_report import DSAC_T; print(DSAC_T.removeprefix("policy:"))')
# The paper's learner beside it (issue 14): figures read from its JSONs.
dsac=$($PY - <<'PYEOF' | tr -d '\n'
import json
def s(path):
    return json.load(open(path))["summary"]
k, h, v6 = s("policies/eval/dsac-t-heldout-seed31415-home.json"), s("results/hil/dsac-t-hil.json"), s("policies/eval/heldout-seed31415-home.json")
run = json.load(open("policies/training/dsac-t-dh-preview-5e4/run.json"))
print(f"The paper's own learner, DSAC-T (DH + preview, the paper's reward, {run['iterations']} iterations, seed {run['seed']}: the best "
      f"finished seed of the Table I grid, policies/make-dsac-t.sh), exported and run through the same pipeline: kinematic, held-out "
      f"plan from home, {k['eps_current_mm']:.3g} / {k['eps_preview_mm']:.3g} mm with {100 * k['aligned_fraction']:.0f} % within 10 mm "
      f"(this policy: {v6['eps_current_mm']:.3g} / {v6['eps_preview_mm']:.3g} mm, {100 * v6['aligned_fraction']:.0f} %); HIL, held-out 30, "
      f"sequential, packaged output stage: {h['eps_current_mm']:.3g} / {h['eps_preview_mm']:.3g} mm, {100 * h['aligned_fraction']:.0f} % within "
      "10 mm.")
hv6 = s("results/hil/policy-default-hil.json")
better = [f"{what} {key}" for what, a, b in (("kinematic", k, v6), ("HIL", h, hv6))
          for key in ("eps_current_mm", "eps_preview_mm", "steps_to_align_mean")
          if a[key] is not None and b[key] is not None and a[key] < b[key]]
print(" It beats this policy on: " + ", ".join(better) + "." if better else " It beats this policy nowhere (errors, steps to align; kinematic and HIL).")
from boomd import paper
p = paper.TABLE1["dsac-t"]
print(f" The paper's DSAC at this budget: {paper.figure(p['current_mm'], 2)} / {paper.figure(p['preview_mm'], 2)} mm (results/paper-budget/, issue 14).")
PYEOF
)
args=(--policy policies/bptt-dh-preview-hil-v6.npz --training-dir training/hil-v6
  --eval "default plan, from home=policies/eval/default-plan-home.json"
  --eval "held-out plan (seed 31415, 100 holes), from home=policies/eval/heldout-seed31415-home.json"
  --eval "held-out plan (seed 606, 30 holes), sequential, HIL (bridge + daemon, packaged output stage: finish, compensation, keep-out)=results/hil/policy-default-hil.json"
  --eval "held-out plan (seed 606, 30 holes), sequential, HIL, finish stage off (the policy's own approach)=results/hil/policy-default-nofinish.json"
  --eval "default plan, sequential, HIL=results/hil/policy-default-defaultplan.json")
args+=(--compare "resolved-rate (classical), held-out plan, from home=policies/eval/heldout-seed31415-home-resolved-rate.json"
  --compare "resolved-rate, held-out 30, sequential, HIL, packaged output stage=results/hil/resolved-rate-hil.json"
  --compare "resolved-rate, held-out 30, sequential, HIL, finish stage off=results/hil/resolved-rate-nofinish.json"
  --compare "v5 $V5 (its base), held-out plan, from home=policies/eval/v5-heldout-seed31415-home.json"
  --compare "v4 $V4 (shipped before this session), default plan, from home=policies/eval/v4-default-plan-home.json"
  --compare "v4 $V4, held-out plan, from home=policies/eval/v4-heldout-seed31415-home.json"
  --compare "v3 $V3, default plan, from home=policies/eval/v3-default-plan-home.json"
  --compare "v3 $V3, held-out plan, from home=policies/eval/v3-heldout-seed31415-home.json"
  --compare "v2 $V2, default plan, from home=policies/eval/v2-default-plan-home.json"
  --compare "v2 $V2, held-out plan, from home=policies/eval/v2-heldout-seed31415-home.json"
  --compare "v2 $V2, default plan, from home, HIL (10 mm ALIGNED, before the precision rule)=policies/eval/v2-hil-default-plan-home.json"
  --compare "v1 $V1, held-out plan, from home=policies/eval/v1-heldout-seed31415-home.json"
  --compare "DSAC-T $DSAC (the paper's learner, 5e4 iterations), held-out plan, from home=policies/eval/dsac-t-heldout-seed31415-home.json"
  --compare "DSAC-T $DSAC, default plan, from home=policies/eval/dsac-t-default-plan-home.json"
  --compare "DSAC-T $DSAC, held-out 30, sequential, HIL, packaged output stage=results/hil/dsac-t-hil.json")
args+=(--bench policies/eval/v2-bench-policy.json
  --command "python -m learn.bptt --out runs/bptt-hil-s2 --seed 2 --iterations 5000 --lr 3e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --init-from $V2 --eval-every 500   # v3; OMP_NUM_THREADS=1, nohup, background"
  --command "boomd export runs/bptt-hil-s2 --out $V3"
  --command "python -m learn.bptt --out runs/bptt-hil-s3 --seed 3 --iterations 3000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 0.5 --sequential-fraction 0.6 --init-from $V3 --eval-every 500   # v4"
  --command "boomd export runs/bptt-hil-s3 --out $V4"
  --command "python -m learn.bptt --out runs/bptt-hil-s5 --seed 5 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 0.5 --sequential-fraction 0.8 --distance-weight 30 --init-from $V4 --eval-every 500   # v5 (v4 was then at boomd/data/policies/)"
  --command "boomd export runs/bptt-hil-s5 --out $V5"
  --command "python -m learn.bptt --out runs/bptt-hil-s6 --seed 6 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 2.0 --sequential-fraction 0.8 --distance-weight 30 --init-from $V5 --eval-every 500   # this one (v6)"
  --command "boomd export runs/bptt-hil-s6 --out boomd/data/policies/bptt-dh-preview-hil-v6.npz   # package data; policies/ holds a symlink"
  --command "boomd eval --controller policy:default --json policies/eval/default-plan-home.json"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller policy:default --json policies/eval/heldout-seed31415-home.json"
  --command "results/hil/make-report.sh --rerun   # the HIL rows (results/hil/*.json)"
  --command "boomd sweep table1 table3 --seeds 5 --iterations 50000 --workers 1 --out runs/table1-5e4   # the paper-budget grid (DSAC-T first)"
  --command "policies/make-dsac-t.sh runs/table1-5e4   # its best DSAC-T run: export to $DSAC, eval, HIL rows"
  --command "policies/make-card.sh   # this card")
args+=(--note "Why this one is shipped: it is v4 fine-tuned twice for the approach, 2000 steps each: v5 with a time-pressure cost (--distance-weight 30: 0.03 per step and mm of collar + toe error, where the precision log has faded far from the hole) and 80 % sequential starts, then v6 with the face cost 4× higher (v5 carried the bit far past the face without the keep-out). v4 is v3 fine-tuned with sequential starts and a 10× face cost; v3 is v2 fine-tuned for the real loop: 75 % of the rollouts through the one actuator model (boomd/actuator.py, randomised over boomd.actuator.ValveRanges) and the daemon's output stage (the limit layer and the deadband compensation of the packaged config), with the previous command in the observation (the daemon supplies it), a smoothness cost (0.02 per step on ‖Δu/a_max‖²) and a face cost (the bit past the face plane before the collar is reached). $held."
  --note "The last millimetre is not the policy's: near the hole the daemon's finish stage (boomd/controllers/finish.py, config finish:) takes over from whatever controller runs and corrects with the joints whose smallest pulse through the valve deadband is worth sending. With it the HIL loop reaches sub-millimetre errors and the packaged ALIGNED tolerances are 0.5 / 0.8 mm; the rows with the finish stage off show the policy's own approach settling millimetres away. Not reached (issue 10): the policy's approach is still slower than resolved-rate's in HIL (steps to align, moving steps; results/hil/README.md), and without the keep-out it carries the bit past the face plane (more than v4 did: the price of v5's time pressure that v6's face cost only partly paid back)."
  --note "Training files: policies/training/hil-v6/ (v5's, v4's and v3's in policies/training/hil-v5/, hil-v4/, hil-v3/; log.csv's actuator_eval_* columns are the in-training evaluation through the nominal actuator model with the output stage, 600 steps from home, no daemon stop). v2's fine-tune and the v1 base run: policies/training/alt-dr-straight-through/ and policies/training/."
  --note "$dsac"
  --note "$ablation"
  --note "Kinematic figures assume the exact, noise-free model; the HIL rows are the sim bridge's valves, encoders and MuJoCo physics with the real daemon, its limit layer, compensation and face keep-out.")
$PY -m learn.model_card "${args[@]}" --out policies/README.md
