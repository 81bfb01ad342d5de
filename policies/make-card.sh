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
v7, v6, v4 = (s(f"policies/eval/{p}heldout-seed31415-home.json") for p in ("", "v6-", "v4-"))
h4, rr = s("results/hil/policy-default-hil.json"), s("results/hil/resolved-rate-hil.json")
print(f"kinematic, held-out plan from home: {v7['eps_current_mm']:.3g} / {v7['eps_preview_mm']:.3g} mm, {v7['steps_ratio_to_bound_mean']:.3g}× the bound "
      f"(v6 {v6['eps_current_mm']:.3g} / {v6['eps_preview_mm']:.3g} mm, {v6['steps_ratio_to_bound_mean']:.3g}×; v4 {v4['eps_current_mm']:.3g} / "
      f"{v4['eps_preview_mm']:.3g} mm, {v4['steps_ratio_to_bound_mean']:.3g}×); HIL on the 30-hole held-out plan (sequential, the packaged "
      f"output stage: finish stage, compensation, keep-out): {h4['eps_current_mm']:.3g} / {h4['eps_preview_mm']:.3g} mm, {100 * h4['aligned_fraction']:.0f} % within 10 mm, "
      f"{h4['steps_to_align_mean']:.0f} steps to align, against resolved-rate's {rr['eps_current_mm']:.3g} / {rr['eps_preview_mm']:.3g} mm, "
      f"{100 * rr['aligned_fraction']:.0f} %, {rr['steps_to_align_mean']:.0f} steps (same output stage; results/hil/README.md)")
PYEOF
)
V6=policies/alt/bptt-dh-preview-hil-v6.npz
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
from learn.config import TrainConfig
run = json.load(open("policies/training/dsac-t-dh-preview-5e4/run.json"))
print(f"The paper's own learner, DSAC-T (DH + preview, the paper's reward, {run['iterations']} iterations, seed {run['seed']}, "
      f"{run['config']['scaling']} observation scaling, {run['config']['start']} training starts"
      + (f", minibatches of {run['config']['batch_size']}" if run['config']['batch_size'] != TrainConfig().batch_size else "")
      + (f", the actor's weights averaged over about {run['config']['actor_average_iterations']} iterations"
         if run['config'].get('actor_average_iterations') else "")
      + ": the best finished seed of the DSAC-T grids at this budget, "
      f"policies/make-dsac-t.sh), exported and run through the same pipeline: kinematic, held-out "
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
args=(--policy policies/bptt-dh-preview-hil-v7.npz --training-dir training/hil-v7
  --eval "default plan, from home=policies/eval/default-plan-home.json"
  --eval "held-out plan (seed 31415, 100 holes), from home=policies/eval/heldout-seed31415-home.json"
  --eval "held-out plan (seed 606, 30 holes), sequential, HIL (bridge + daemon, packaged output stage: finish, compensation, keep-out)=results/hil/policy-default-hil.json"
  --eval "held-out plan (seed 606, 30 holes), sequential, HIL, finish stage off (the policy's own approach)=results/hil/policy-default-nofinish.json"
  --eval "default plan, sequential, HIL=results/hil/policy-default-defaultplan.json")
args+=(--compare "resolved-rate (classical), held-out plan, from home=policies/eval/heldout-seed31415-home-resolved-rate.json"
  --compare "resolved-rate, held-out 30, sequential, HIL, packaged output stage=results/hil/resolved-rate-hil.json"
  --compare "resolved-rate, held-out 30, sequential, HIL, finish stage off=results/hil/resolved-rate-nofinish.json"
  --compare "v6 $V6 (shipped before this one), held-out plan, from home=policies/eval/v6-heldout-seed31415-home.json"
  --compare "v6 $V6, default plan, from home=policies/eval/v6-default-plan-home.json"
  --compare "v6 $V6, held-out 30, sequential, HIL, packaged output stage=results/time-cost/eval/v6-hil-keepout-true.json"
  --compare "v6 $V6, held-out 30, sequential, HIL, keep-out off=results/time-cost/eval/v6-hil-keepout-false.json"
  --compare "v5 $V5 (v6's base), held-out plan, from home=policies/eval/v5-heldout-seed31415-home.json"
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
args+=(--bench policies/eval/bench-policy.json
  --command "python -m learn.bptt --out runs/bptt-hil-s2 --seed 2 --iterations 5000 --lr 3e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --init-from $V2 --eval-every 500   # v3; OMP_NUM_THREADS=1, nohup, background"
  --command "boomd export runs/bptt-hil-s2 --out $V3"
  --command "python -m learn.bptt --out runs/bptt-hil-s3 --seed 3 --iterations 3000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 0.5 --sequential-fraction 0.6 --init-from $V3 --eval-every 500   # v4"
  --command "boomd export runs/bptt-hil-s3 --out $V4"
  --command "python -m learn.bptt --out runs/bptt-hil-s5 --seed 5 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 0.5 --sequential-fraction 0.8 --distance-weight 30 --init-from $V4 --eval-every 500   # v5 (v4 was then at boomd/data/policies/)"
  --command "boomd export runs/bptt-hil-s5 --out $V5"
  --command "python -m learn.bptt --out runs/bptt-hil-s6 --seed 6 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 2.0 --sequential-fraction 0.8 --distance-weight 30 --init-from $V5 --eval-every 500   # this one (v6)"
  --command "boomd export runs/bptt-hil-s6 --out $V6   # v6 (then package data)"
  --command "V6ARGS='--domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --sequential-fraction 0.8 --distance-weight 30 --eval-every 500'   # v6's own options, below"
  --command "python -m learn.bptt --out runs/time/b-pm-w10 --seed 32 --lr 2e-4 --iterations 2000 \$V6ARGS --face-weight 2.0 --init-from $V6 --time-weight 10 --time-per-move --time-goal bound   # results/time-cost/policies/b-pm-w10.npz"
  --command "python -m learn.bptt --out runs/time/b-pm-w30 --seed 33 --lr 3e-4 --iterations 3000 \$V6ARGS --face-weight 2.0 --init-from results/time-cost/policies/b-pm-w10.npz --time-weight 30 --time-per-move --time-goal bound   # results/time-cost/policies/b-pm-w30.npz"
  --command "python -m learn.bptt --out runs/time/bf-w30-f10 --seed 36 --lr 2e-4 --iterations 2000 \$V6ARGS --face-observation --face-weight 10.0 --init-from results/time-cost/policies/b-pm-w30.npz --time-weight 30 --time-per-move --time-goal bound   # this one (v7)"
  --command "boomd export runs/time/bf-w30-f10 --out boomd/data/policies/bptt-dh-preview-hil-v7.npz   # package data; policies/ holds a symlink (the ONNX twin moved to policies/)"
  --command "boomd eval --controller policy:default --json policies/eval/default-plan-home.json"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller policy:default --json policies/eval/heldout-seed31415-home.json"
  --command "results/hil/make-report.sh --rerun   # the HIL rows (results/hil/*.json)"
  --command "boomd sweep table1 table3 --seeds 5 --iterations 50000 --workers 1 --out runs/table1-5e4   # the paper-budget grid (DSAC-T first)"
  --command "policies/make-dsac-t.sh runs/table1-5e4 runs/table1-centimetre runs/table1-coarse runs/table1-coarse-near runs/table1-coarse-near-average runs/table1-coarse-near-window10k runs/table1-coarse-near-batch1024-window10k runs/table1-coarse-near-window20k-confirm   # the best DSAC-T run of the 5e4 grids: export to $DSAC, eval, HIL rows"
  --command "policies/make-card.sh   # this card")
# Why v7 replaced v6, and what it still misses: figures read from the HIL JSONs (results/hil, results/time-cost).
why=$($PY - <<'PYEOF' | tr -d '\n'
import json, statistics as st
def j(path):
    return json.load(open(path))
def ratio(r):
    return st.mean(h["steps_to_align"] / h["time_optimal_steps"] for h in r["holes"] if h["steps_to_align"])
def aligned(r):
    return f"{sum(bool(h['daemon_aligned']) for h in r['holes'])}/{len(r['holes'])}"
def face(r):
    return max(h["face_overshoot_mm"] for h in r["holes"])
v7, v7off = j("results/hil/policy-default-hil.json"), j("results/hil/policy-default-nokeepout.json")
v6, v6off = j("results/time-cost/eval/v6-hil-keepout-true.json"), j("results/time-cost/eval/v6-hil-keepout-false.json")
rr = j("results/hil/resolved-rate-hil.json")
k7, k6 = j("results/time-cost/eval/bf-w30-f10-sequential.json"), j("results/face-trade/v6-sequential.json")
steps = lambda r: r["summary"]["steps_to_align_mean"]  # noqa: E731
moving = lambda r: r["summary"]["moving_steps_integrated_mean"]  # noqa: E731
print(f"Why this one is shipped: in HIL (held-out 30, sequential, packaged output stage) it aligns a hole in {steps(v7):.1f} steps on "
      f"average against v6's {steps(v6):.1f} (resolved-rate {steps(rr):.1f}), with {moving(v7):.1f} moving steps ({moving(v7) / moving(rr):.2f}× "
      f"resolved-rate's; v6 {moving(v6) / moving(rr):.2f}×), the daemon ALIGNED on {aligned(v7)} (v6 {aligned(v6)}); without the keep-out "
      f"(the policy alone at the face) its bit goes at most {face(v7off):.0f} mm past the face plane (v6 {face(v6off):.0f} mm; kinematic, "
      f"sequential: {face(k7):.0f} against {face(k6):.0f} mm), {aligned(v7off)} ALIGNED. Its steps / bound, a mean of per-hole ratios, "
      f"is higher: {ratio(v7):.2f} against v6's {ratio(v6):.2f} (the short moves; results/time-cost/README.md). ")
print("It is v6 fine-tuned three times (results/time-cost): with the time-optimal problem's cost to go per move "
      "(--time-weight 10, then 30, --time-per-move, --time-goal bound: the steps the slowest joint still needs to the bound's own "
      "posture), then with the seek's face gap in its observation (--face-observation; the daemon supplies it) and the face cost "
      "5× v6's (--face-weight 10). v6 is v4 fine-tuned with time pressure (--distance-weight 30), 80 % sequential starts and a 4× face "
      "cost; v4 and v3 are v2 fine-tuned for the real loop: 75 % of the rollouts through the one actuator model (boomd/actuator.py, "
      "randomised over boomd.actuator.ValveRanges) and the daemon's output stage (the limit layer and the deadband compensation), "
      "with the previous command in the observation (the daemon supplies it), a smoothness cost and a face cost.")
PYEOF
)
args+=(--note "$why $held."
  --note "The last millimetre is not the policy's: near the hole the daemon's finish stage (boomd/controllers/finish.py, config finish:) takes over from whatever controller runs and corrects with the joints whose smallest pulse through the valve deadband is worth sending, and repositions inside the braking margins where a joint the hole needs is parked at its stop. With it the HIL loop reaches sub-millimetre errors and the packaged ALIGNED tolerances are 0.5 / 0.8 mm; the rows with the finish stage off show the policy's own approach settling millimetres away. Not reached (issue 10): steps to align within 1.5× the time-optimal bound (the policy is slowest on the short moves the revolute joints make alone), without the keep-out, the bit behind the face plane within 0.5 mm, and the accuracy and steps-to-align comparisons with resolved-rate at each one's best output-stage setting (results/hil/README.md)."
  --note "Training files: policies/training/hil-v7/ (its two steps from v6, b-pm-w10 and b-pm-w30: results/time-cost/training/; v6's, v5's, v4's and v3's in policies/training/hil-v6/, hil-v5/, hil-v4/, hil-v3/; log.csv's actuator_eval_* columns are the in-training evaluation through the nominal actuator model with the output stage, 600 steps from home, no daemon stop). v2's fine-tune and the v1 base run: policies/training/alt-dr-straight-through/ and policies/training/."
  --note "$dsac"
  --note "$ablation"
  --note "Kinematic figures assume the exact, noise-free model; the HIL rows are the sim bridge's valves, encoders and MuJoCo physics with the real daemon, its limit layer, compensation and face keep-out.")
$PY -m learn.model_card "${args[@]}" --out policies/README.md
