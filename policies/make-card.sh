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
      f"the shipped run's joint form at the same step: {joint[0]:.2f} / {joint[1]:.2f} mm (worst collar {joint[2]:.1f} mm). "
      "A single run each, so a direction, not a measured effect size.")
PYEOF
)
args=(--policy policies/bptt-dh-preview-v1.npz
  --eval "default plan, from home=policies/eval/default-plan-home.json"
  --eval "held-out plan (seed 31415, 100 holes), from home=policies/eval/heldout-seed31415-home.json"
  --eval "default plan, sequential=policies/eval/default-plan-sequential.json")
[ -f policies/eval/hil-default-plan-home.json ] && args+=(--eval "default plan, from home, HIL (bridge + daemon)=policies/eval/hil-default-plan-home.json")
args+=(--compare "resolved-rate (classical), held-out plan, from home=policies/eval/heldout-seed31415-home-resolved-rate.json"
  --compare "alternative policies/alt/bptt-dh-preview-dr-st.npz, held-out plan, from home=policies/eval/alt-dr-st-heldout-seed31415-home.json")
[ -f policies/eval/alt-dr-st-hil-default-plan-home.json ] && args+=(--compare "alternative policies/alt/bptt-dh-preview-dr-st.npz, default plan, from home, HIL=policies/eval/alt-dr-st-hil-default-plan-home.json")
[ -f policies/eval/alt-nodr-heldout-seed31415-home.json ] && args+=(--compare "ablation policies/alt/bptt-dh-preview-nodr.npz (no randomisation), held-out plan, from home=policies/eval/alt-nodr-heldout-seed31415-home.json")
[ -f policies/eval/alt-nodr-hil-default-plan-home.json ] && args+=(--compare "ablation policies/alt/bptt-dh-preview-nodr.npz (no randomisation), default plan, from home, HIL=policies/eval/alt-nodr-hil-default-plan-home.json")
args+=(--bench policies/eval/bench-policy.json
  --command "boomd train --algo bptt --seed 0 --domain-randomization --iterations 6000 --out runs/bptt-dr-s0   # OMP_NUM_THREADS=1, nohup, background"
  --command "boomd plan sample --seed 31415 --holes 100 --name heldout-seed31415-n100 --out policies/heldout-seed31415-n100.yaml"
  --command "boomd export runs/bptt-dr-s0 --out policies/bptt-dh-preview-v1.npz"
  --command "boomd eval --controller policy:default --json policies/eval/default-plan-home.json"
  --command "boomd eval --controller policy:default --start sequential --json policies/eval/default-plan-sequential.json"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller policy:default --json policies/eval/heldout-seed31415-home.json"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller resolved-rate --json policies/eval/heldout-seed31415-home-resolved-rate.json"
  --command "boomd export runs/bptt-dr-s0 --out policies/bptt-dh-preview-v1.npz --eval policies/eval/default-plan-home.json --eval policies/eval/default-plan-sequential.json --eval policies/eval/heldout-seed31415-home.json   # embeds the figures; same weights"
  --command "boomd demo --controller policy:default --start home --json policies/eval/hil-default-plan-home.json"
  --command "boomd bench policy --json policies/eval/bench-policy.json"
  --command "python -m learn.bptt --init-from runs/bptt-dr-s0/checkpoint.pt --seed 1 --domain-randomization --dr-deadband-gradient straight-through --iterations 1500 --lr 2e-4 --eval-every 250 --out runs/bptt-dr-st-s1   # the alternative"
  --command "boomd export runs/bptt-dr-st-s1 --out policies/alt/bptt-dh-preview-dr-st.npz"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller policy:policies/alt/bptt-dh-preview-dr-st.npz --json policies/eval/alt-dr-st-heldout-seed31415-home.json"
  --command "boomd demo --controller policy:policies/alt/bptt-dh-preview-dr-st.npz --start home --json policies/eval/alt-dr-st-hil-default-plan-home.json"
  --command "boomd train --algo bptt --seed 0 --iterations 6000 --out runs/bptt-s0   # the no-randomisation ablation"
  --command "boomd export runs/bptt-s0 --out policies/alt/bptt-dh-preview-nodr.npz"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller policy:policies/alt/bptt-dh-preview-nodr.npz --json policies/eval/alt-nodr-heldout-seed31415-home.json"
  --command "boomd demo --controller policy:policies/alt/bptt-dh-preview-nodr.npz --start home --json policies/eval/alt-nodr-hil-default-plan-home.json"
  --command "policies/make-card.sh   # this card"
  --note "Training seed 0 draws the training targets and start postures; the held-out plan's seed 31415 is used nowhere in training (the in-training evaluation uses seed 1000003)."
  --note "$ablation"
  --note "Domain randomisation was on for half of the rollouts. The ablation rows above (policies/alt/bptt-dh-preview-nodr.npz: the same command without --domain-randomization, seed 0, 6000 steps; training files in policies/training/ablation-no-dr/) show what it cost or gained in kinematic and HIL accuracy; one seed each."
  --note "run.json's source_revision was taken when training ended (the version that trained did so); learn/bptt.py at that commit is byte-identical to b13387a, the commit it was launched from. The trainer now records the revision at the start."
  --note "The eval JSONs name the file's sha256 before the figures were embedded by the second export; their weights_sha256 is the shipped file's."
  --note "Sequential starts (each hole from the last one's posture) are short moves with small time-optimal bounds; the policy's final approach into the 10 mm ball takes a similar number of steps whatever the distance, so its ratio to the bound is high there. The ≤ 1.25 target is stated from home."
  --note "HIL: the daemon ends each seek once its measured errors stay within its alignment tolerance (boomd.yaml alignment.tol_mm, 10 mm) for 5 cycles, so the HIL errors are those where the boom comes to rest after that stop, not the policy's precision; a tighter tolerance there is the HIL loop's lever."
  --note "The alternative policies/alt/bptt-dh-preview-dr-st.npz (not the default): the shipped run fine-tuned for 1500 steps (seed 1, lr 2e-4) with a straight-through gradient through the valve deadband (below it the exact gradient is zero, so a policy stuck just short of the target learns nothing). Through the actuator model it stalls less (the actuator_eval_* columns of policies/training/alt-dr-straight-through/log.csv, and its HIL row above), but it costs kinematic accuracy and keeps the joints moving (see its held-out row), so by the rule 'randomise only if it costs no kinematic accuracy' it is not the default. Run it with --controller policy:policies/alt/bptt-dh-preview-dr-st.npz. Its run.json records the command as 'bptt.py …'; it was python -m learn.bptt (fixed since)."
  --note "Kinematic figures assume the exact, noise-free model; the HIL rows are the sim bridge's valves, encoders and MuJoCo physics with the real daemon and its limit layer.")
$PY -m learn.model_card "${args[@]}" --out policies/README.md
