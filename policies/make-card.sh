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
# Two figures the notes compare, read from the eval JSONs (shipped vs v1, held-out plan from home, kinematic).
held=$($PY - <<'PYEOF'
import json
s = {k: json.load(open(f"policies/eval/{p}heldout-seed31415-home.json"))["summary"] for k, p in (("v2", ""), ("v1", "v1-"))}
h = {k: json.load(open(f"policies/eval/{p}hil-default-plan-home.json"))["summary"] for k, p in (("v2", ""), ("v1", "v1-"))}
print(f"{s['v2']['eps_current_mm']:.3g} / {s['v2']['eps_preview_mm']:.3g} mm against v1's {s['v1']['eps_current_mm']:.2g} / {s['v1']['eps_preview_mm']:.2g} mm "
      f"on the held-out plan, with {s['v2']['moving_steps_integrated_mean']:.0f} joint-moving steps per hole against {s['v1']['moving_steps_integrated_mean']:.0f}; "
      f"in the HIL loop on the default plan from home it aligned {100 * h['v2']['aligned_fraction']:.1f} % of the holes against v1's {100 * h['v1']['aligned_fraction']:.1f} %")
PYEOF
)
V1=policies/alt/bptt-dh-preview-v1.npz
args=(--policy policies/bptt-dh-preview-dr-st-v2.npz --training-dir training/alt-dr-straight-through
  --eval "default plan, from home=policies/eval/default-plan-home.json"
  --eval "held-out plan (seed 31415, 100 holes), from home=policies/eval/heldout-seed31415-home.json"
  --eval "default plan, sequential=policies/eval/default-plan-sequential.json"
  --eval "default plan, from home, HIL (bridge + daemon)=policies/eval/hil-default-plan-home.json")
args+=(--compare "resolved-rate (classical), held-out plan, from home=policies/eval/heldout-seed31415-home-resolved-rate.json"
  --compare "v1 $V1, default plan, from home=policies/eval/v1-default-plan-home.json"
  --compare "v1 $V1, held-out plan, from home=policies/eval/v1-heldout-seed31415-home.json"
  --compare "v1 $V1, default plan, sequential=policies/eval/v1-default-plan-sequential.json"
  --compare "v1 $V1, default plan, from home, HIL=policies/eval/v1-hil-default-plan-home.json")
[ -f policies/eval/alt-nodr-heldout-seed31415-home.json ] && args+=(--compare "ablation policies/alt/bptt-dh-preview-nodr.npz (no randomisation), held-out plan, from home=policies/eval/alt-nodr-heldout-seed31415-home.json")
[ -f policies/eval/alt-nodr-hil-default-plan-home.json ] && args+=(--compare "ablation policies/alt/bptt-dh-preview-nodr.npz (no randomisation), default plan, from home, HIL=policies/eval/alt-nodr-hil-default-plan-home.json")
args+=(--bench policies/eval/bench-policy.json
  --command "boomd train --algo bptt --seed 0 --domain-randomization --iterations 6000 --out runs/bptt-dr-s0   # v1 and the base of the shipped one; OMP_NUM_THREADS=1, nohup, background"
  --command "boomd plan sample --seed 31415 --holes 100 --name heldout-seed31415-n100 --out policies/heldout-seed31415-n100.yaml"
  --command "boomd export runs/bptt-dr-s0 --out policies/bptt-dh-preview-v1.npz --eval …   # v1, shipped until it moved (git mv, unchanged) to $V1"
  --command "python -m learn.bptt --init-from runs/bptt-dr-s0/checkpoint.pt --seed 1 --domain-randomization --dr-deadband-gradient straight-through --iterations 1500 --lr 2e-4 --eval-every 250 --out runs/bptt-dr-st-s1   # the shipped one"
  --command "boomd export runs/bptt-dr-st-s1 --out policies/bptt-dh-preview-dr-st-v2.npz"
  --command "boomd eval --controller policy:default --json policies/eval/default-plan-home.json"
  --command "boomd eval --controller policy:default --start sequential --json policies/eval/default-plan-sequential.json"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller policy:default --json policies/eval/heldout-seed31415-home.json"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller resolved-rate --json policies/eval/heldout-seed31415-home-resolved-rate.json"
  --command "boomd export runs/bptt-dr-st-s1 --out policies/bptt-dh-preview-dr-st-v2.npz --eval policies/eval/default-plan-home.json --eval policies/eval/default-plan-sequential.json --eval policies/eval/heldout-seed31415-home.json   # embeds the figures; same weights"
  --command "boomd demo --controller policy:default --start home --json policies/eval/hil-default-plan-home.json"
  --command "boomd bench policy --json policies/eval/bench-policy.json"
  --command "boomd eval --controller policy:$V1 --json policies/eval/v1-default-plan-home.json   # and --start sequential, --plan policies/heldout-seed31415-n100.yaml: the v1-*.json rows"
  --command "boomd demo --controller policy:$V1 --start home --json policies/eval/v1-hil-default-plan-home.json"
  --command "boomd train --algo bptt --seed 0 --iterations 6000 --out runs/bptt-s0   # the no-randomisation ablation"
  --command "boomd export runs/bptt-s0 --out policies/alt/bptt-dh-preview-nodr.npz"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller policy:policies/alt/bptt-dh-preview-nodr.npz --json policies/eval/alt-nodr-heldout-seed31415-home.json"
  --command "boomd demo --controller policy:policies/alt/bptt-dh-preview-nodr.npz --start home --json policies/eval/alt-nodr-hil-default-plan-home.json"
  --command "policies/make-card.sh   # this card"
  --note "Why this one is shipped: it is v1 (runs/bptt-dr-s0, below) fine-tuned for 1500 steps (seed 1, lr 2e-4) with a straight-through gradient through the valve deadband (below it the exact gradient is zero, so a policy stuck just short of the target learns nothing). It trades kinematic precision for robustness in the HIL loop: $held. v1 converges on the ideal model but, through the valves, stalls short of the target in the deadband. Both meet the kinematic targets; the HIL comparison on the 30-hole held-out plan is in results/hil/README.md. v1 is kept as $V1 (run it with --controller policy:$V1): it is the most accurate on the ideal model."
  --note "Training: the fine-tune's log, curve and run.json are in policies/training/alt-dr-straight-through/ (its actuator_eval_* columns are the in-training evaluation through the actuator model); the base run's (v1's) are in policies/training/. The training seed 0 of the base run and seed 1 of the fine-tune draw the training targets and start postures; the held-out plan's seed 31415 is used nowhere in training."
  --note "$ablation"
  --note "Domain randomisation was on for half of the rollouts in both runs. The ablation rows above (policies/alt/bptt-dh-preview-nodr.npz: the base command without --domain-randomization, seed 0, 6000 steps; training files in policies/training/ablation-no-dr/) show what it cost or gained in kinematic and HIL accuracy; one seed each."
  --note "The fine-tune's run.json records its command as 'bptt.py …' (shown above); it was python -m learn.bptt (fixed since)."
  --note "The eval JSONs name the file's sha256 before the figures were embedded by the second export; their weights_sha256 is the shipped file's. v1's rows are v1's file as it is now in policies/alt/."
  --note "Sequential starts (each hole from the last one's posture) are short moves with small time-optimal bounds; the policy's final approach into the 10 mm ball takes a similar number of steps whatever the distance, so its ratio to the bound is high there. The ≤ 1.25 target is stated from home."
  --note "HIL: the daemon goes to ALIGNED only once its measured errors are within its alignment tolerance (boomd.yaml alignment.tol_mm) and the boom has settled, and goes back to SEEKING if it drifts out; so the HIL errors are those where the boom comes to rest, not the policy's precision on the ideal model."
  --note "Kinematic figures assume the exact, noise-free model; the HIL rows are the sim bridge's valves, encoders and MuJoCo physics with the real daemon and its limit layer.")
$PY -m learn.model_card "${args[@]}" --out policies/README.md
