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
# Figures the notes compare, read from the JSONs (the shipped policy vs v7, v6 and resolved-rate; HIL from results/hil/).
held=$($PY - <<'PYEOF'
import json
def s(path):
    return json.load(open(path))["summary"]
v8, v7, v6 = (s(f"policies/eval/{p}heldout-seed31415-home.json") for p in ("", "v7-", "v6-"))
h4, rr = s("results/hil/policy-default-hil.json"), s("results/hil/resolved-rate-hil.json")
print(f"kinematic, held-out plan from home: {v8['eps_current_mm']:.3g} / {v8['eps_preview_mm']:.3g} mm, {v8['steps_ratio_to_bound_mean']:.3g}× the bound "
      f"(v7 {v7['eps_current_mm']:.3g} / {v7['eps_preview_mm']:.3g} mm, {v7['steps_ratio_to_bound_mean']:.3g}×; v6 {v6['eps_current_mm']:.3g} / "
      f"{v6['eps_preview_mm']:.3g} mm, {v6['steps_ratio_to_bound_mean']:.3g}×); HIL on the 30-hole held-out plan (sequential, the packaged "
      f"output stage: finish stage, compensation, keep-out): {h4['eps_current_mm']:.3g} / {h4['eps_preview_mm']:.3g} mm, {100 * h4['aligned_fraction']:.0f} % within 10 mm, "
      f"{h4['steps_to_align_mean']:.0f} steps to align, against resolved-rate's {rr['eps_current_mm']:.3g} / {rr['eps_preview_mm']:.3g} mm, "
      f"{100 * rr['aligned_fraction']:.0f} %, {rr['steps_to_align_mean']:.0f} steps (same output stage; results/hil/README.md)")
PYEOF
)
V7=policies/alt/bptt-dh-preview-hil-v7.npz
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
k, h, shipped = s("policies/eval/dsac-t-heldout-seed31415-home.json"), s("results/hil/dsac-t-hil.json"), s("policies/eval/heldout-seed31415-home.json")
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
      f"(this policy: {shipped['eps_current_mm']:.3g} / {shipped['eps_preview_mm']:.3g} mm, {100 * shipped['aligned_fraction']:.0f} %); HIL, held-out 30, "
      f"sequential, packaged output stage: {h['eps_current_mm']:.3g} / {h['eps_preview_mm']:.3g} mm, {100 * h['aligned_fraction']:.0f} % within "
      "10 mm.")
hshipped = s("results/hil/policy-default-hil.json")
better = [f"{what} {key}" for what, a, b in (("kinematic", k, shipped), ("HIL", h, hshipped))
          for key in ("eps_current_mm", "eps_preview_mm", "steps_to_align_mean")
          if a[key] is not None and b[key] is not None and a[key] < b[key]]
print(" It beats this policy on: " + ", ".join(better) + "." if better else " It beats this policy nowhere (errors, steps to align; kinematic and HIL).")
from boomd import paper
p = paper.TABLE1["dsac-t"]
print(f" The paper's DSAC at this budget: {paper.figure(p['current_mm'], 2)} / {paper.figure(p['preview_mm'], 2)} mm (results/paper-budget/, issue 14).")
PYEOF
)
args=(--policy policies/bptt-dh-preview-hil-v8.npz --training-dir training/hil-v8
  --eval "default plan, from home=policies/eval/default-plan-home.json"
  --eval "held-out plan (seed 31415, 100 holes), from home=policies/eval/heldout-seed31415-home.json"
  --eval "held-out plan (seed 606, 30 holes), sequential, HIL (bridge + daemon, packaged output stage: finish, compensation, keep-out)=results/hil/policy-default-hil.json"
  --eval "held-out plan (seed 606, 30 holes), sequential, HIL, finish stage off (the policy's own approach)=results/hil/policy-default-nofinish.json"
  --eval "default plan, sequential, HIL=results/hil/policy-default-defaultplan.json")
args+=(--compare "resolved-rate (classical), held-out plan, from home=policies/eval/heldout-seed31415-home-resolved-rate.json"
  --compare "resolved-rate, held-out 30, sequential, HIL, packaged output stage=results/hil/resolved-rate-hil.json"
  --compare "resolved-rate, held-out 30, sequential, HIL, finish stage off=results/hil/resolved-rate-nofinish.json"
  --compare "v7 $V7 (shipped before this one), held-out plan, from home=policies/eval/v7-heldout-seed31415-home.json"
  --compare "v7 $V7, default plan, from home=policies/eval/v7-default-plan-home.json"
  --compare "v7 $V7, held-out 30, sequential, HIL, packaged output stage=results/funnel/eval/v7-hil-keepout-true.json"
  --compare "v7 $V7, held-out 30, sequential, HIL, keep-out off=results/funnel/eval/v7-hil-keepout-false.json"
  --compare "v6 $V6 (shipped before v7), held-out plan, from home=policies/eval/v6-heldout-seed31415-home.json"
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
  --command "python -m learn.bptt --out runs/bptt-hil-s6 --seed 6 --iterations 2000 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 2.0 --sequential-fraction 0.8 --distance-weight 30 --init-from $V5 --eval-every 500   # v6"
  --command "boomd export runs/bptt-hil-s6 --out $V6   # v6 (then package data)"
  --command "V6ARGS='--domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --sequential-fraction 0.8 --distance-weight 30 --eval-every 500'   # v6's own options, below"
  --command "python -m learn.bptt --out runs/time/b-pm-w10 --seed 32 --lr 2e-4 --iterations 2000 \$V6ARGS --face-weight 2.0 --init-from $V6 --time-weight 10 --time-per-move --time-goal bound   # results/time-cost/policies/b-pm-w10.npz"
  --command "python -m learn.bptt --out runs/time/b-pm-w30 --seed 33 --lr 3e-4 --iterations 3000 \$V6ARGS --face-weight 2.0 --init-from results/time-cost/policies/b-pm-w10.npz --time-weight 30 --time-per-move --time-goal bound   # results/time-cost/policies/b-pm-w30.npz"
  --command "python -m learn.bptt --out runs/time/bf-w30-f10 --seed 36 --lr 2e-4 --iterations 2000 \$V6ARGS --face-observation --face-weight 10.0 --init-from results/time-cost/policies/b-pm-w30.npz --time-weight 30 --time-per-move --time-goal bound   # v7"
  --command "boomd export runs/time/bf-w30-f10 --out $V7   # v7 (package data while it was shipped)"
  --command "python -m learn.bptt --out runs/time/be-w10-r300 --seed 440 --lr 2e-4 --iterations 1500 \$V6ARGS --face-observation --face-weight 10.0 --init-from $V7 --time-weight 30 --time-per-move --time-goal bound --expert resolved-rate --expert-weight 10 --expert-radius-mm 300   # this one (v8; results/funnel; v7 was then package data, boomd/data/policies/)"
  --command "boomd export runs/time/be-w10-r300 --out results/funnel/policies/be-w10-r300.npz   # copied to boomd/data/policies/bptt-dh-preview-hil-v8.npz (package data; policies/ holds a symlink and the ONNX twin)"
  --command "boomd eval --controller policy:default --json policies/eval/default-plan-home.json"
  --command "boomd eval --plan policies/heldout-seed31415-n100.yaml --controller policy:default --json policies/eval/heldout-seed31415-home.json"
  --command "results/hil/make-report.sh --rerun   # the HIL rows (results/hil/*.json)"
  --command "boomd sweep table1 table3 --seeds 5 --iterations 50000 --workers 1 --out runs/table1-5e4   # the paper-budget grid (DSAC-T first)"
  --command "policies/make-dsac-t.sh runs/table1-5e4 runs/table1-centimetre runs/table1-coarse runs/table1-coarse-near runs/table1-coarse-near-average runs/table1-coarse-near-window10k runs/table1-coarse-near-batch1024-window10k runs/table1-coarse-near-window20k-confirm   # the best DSAC-T run of the 5e4 grids: export to $DSAC, eval, HIL rows"
  --command "policies/make-card.sh   # this card")
# Why v8 replaced v7, and what it still misses: figures read from the HIL JSONs (results/hil, results/funnel).
why=$($PY - <<'PYEOF' | tr -d '\n'
import json, statistics as st
def j(path):
    return json.load(open(path))
def ratio(r):
    return st.mean(h["steps_to_align"] / h["time_optimal_steps"] for h in r["holes"] if h["steps_to_align"] and h["time_optimal_steps"])
def aligned(r):
    return f"{sum(bool(h['daemon_aligned']) for h in r['holes'])}/{len(r['holes'])}"
def face(r):
    return max(h["face_overshoot_mm"] for h in r["holes"])
v8, v8off = j("results/hil/policy-default-hil.json"), j("results/hil/policy-default-nokeepout.json")
v7, v7off = j("results/funnel/eval/v7-hil-keepout-true.json"), j("results/funnel/eval/v7-hil-keepout-false.json")
f8, f8off = j("results/funnel/fresh/be-w10-r300-keepout-true.json"), j("results/funnel/fresh/be-w10-r300-keepout-false.json")
f7, f7off = j("results/funnel/fresh/bptt-dh-preview-hil-v7-keepout-true.json"), j("results/funnel/fresh/bptt-dh-preview-hil-v7-keepout-false.json")
rr = j("results/hil/resolved-rate-hil.json")
steps = lambda r: r["summary"]["steps_to_align_mean"]  # noqa: E731
worst = lambda r: max(r["summary"]["eps_current_mm_max"], r["summary"]["eps_preview_mm_max"])  # noqa: E731
home8, home7 = (j(f"policies/eval/{p}heldout-seed31415-home.json")["summary"] for p in ("", "v7-"))
from sim_bridge.hil_report import KINEMATIC_TARGETS, TARGETS, paired_difference, with_ratio
ok = (home8["eps_preview_mm"] <= KINEMATIC_TARGETS["eps_preview_mm"] and v8["summary"]["eps_preview_mm"] <= TARGETS["eps_preview_mm"]
      and worst(v8) <= TARGETS["worst_mm"] and face(v8) <= TARGETS["face_overshoot_mm_max"])
inside = "each still within the issue's target" if ok else "not all within the issue's targets"
def interval(a, b):
    m, lo, hi, n = paired_difference(with_ratio(a), with_ratio(b), "ratio")
    return f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}] ({'holds' if lo <= 0.0 <= hi else 'excludes'} 0, {n} holes)"
print(f"Why this one is shipped: it met the rule results/funnel/make.sh set before its evaluations (through HIL on the held-out "
      f"30, sequential, packaged output stage, steps / bound and the policy-alone face overshoot both below v7's, the accuracy "
      f"targets kept, from home ≤ 0.05 mm at ≤ 1.15× the bound) and was confirmed on a plan drawn after the rule (seed 1225, 30 "
      f"holes): steps / bound {ratio(v8):.2f} against v7's {ratio(v7):.2f} on the held-out plan ({ratio(f8):.2f} against "
      f"{ratio(f7):.2f} on the fresh one), the bit at most {face(v8off):.1f} mm past the face plane without the keep-out "
      f"(v7 {face(v7off):.0f}; fresh plan {face(f8off):.1f} against {face(f7off):.1f}), ALIGNED on {aligned(v8)} ({aligned(f8)} fresh). "
      f"Per hole, its steps / bound minus v7's: {interval(v8, v7)} on the held-out plan, {interval(f8, f7)} on the fresh one "
      f"(mean [95 % bootstrap interval]; results/funnel/README.md). Mean steps to align: {steps(v8):.1f} (v7 {steps(v7):.1f}, "
      f"resolved-rate {steps(rr):.1f}). The cost of it ({inside}): from home ε_preview "
      f"{home8['eps_preview_mm']:.3g} mm (v7 {home7['eps_preview_mm']:.3g}); HIL ε_preview {v8['summary']['eps_preview_mm']:.3g} mm "
      f"(v7 {v7['summary']['eps_preview_mm']:.3g}), worst {worst(v8):.3g} (v7 {worst(v7):.3g}); the face with the keep-out on "
      f"{face(v8):.3g} mm (v7 {face(v7):.3g}). (The training command above names v7 where it was then, boomd/data/policies/; it is "
      "now policies/alt/bptt-dh-preview-hil-v7.npz.) ")
print("It is v7 fine-tuned (1500 steps) with resolved-rate's task rates as labels on the rollouts' own states within 300 mm "
      "of the collar (--expert resolved-rate --expert-weight 10 --expert-radius-mm 300, DAgger-style), beside v7's own costs. "
      "v7 is v6 fine-tuned with the time-optimal problem's cost to go per move and the seek's face gap in its observation "
      "(results/time-cost); v6 and the earlier versions were trained for the real loop: 75 % of the rollouts through the one "
      "actuator model (boomd/actuator.py, randomised over boomd.actuator.ValveRanges) and the daemon's output stage (the limit "
      "layer and the deadband compensation), with the previous command in the observation (the daemon supplies it), a "
      "smoothness cost and a face cost.")
PYEOF
)
args+=(--note "$why $held."
  --note "The last millimetre is not the policy's: near the hole the daemon's finish stage (boomd/controllers/finish.py, config finish:) takes over from whatever controller runs and corrects with the joints whose smallest pulse through the valve deadband is worth sending, and repositions inside the braking margins where a joint the hole needs is parked at its stop. With it the HIL loop reaches sub-millimetre errors and the packaged ALIGNED tolerances are 0.5 / 0.8 mm; the rows with the finish stage off show the policy's own approach settling millimetres away. Not reached (issue 10): steps to align within 1.5× the time-optimal bound (the policy is slowest on the short moves the revolute joints make alone), without the keep-out, the bit behind the face plane within 0.5 mm, and the accuracy and steps-to-align comparisons with resolved-rate at each one's best output-stage setting (results/hil/README.md)."
  --note "Training files: policies/training/hil-v8/; v7's in policies/training/hil-v7/ (its two steps from v6, b-pm-w10 and b-pm-w30: results/time-cost/training/); v6's, v5's, v4's and v3's in policies/training/hil-v6/, hil-v5/, hil-v4/, hil-v3/; log.csv's actuator_eval_* columns are the in-training evaluation through the nominal actuator model with the output stage, 600 steps from home, no daemon stop). v2's fine-tune and the v1 base run: policies/training/alt-dr-straight-through/ and policies/training/."
  --note "$dsac"
  --note "$ablation"
  --note "Kinematic figures assume the exact, noise-free model; the HIL rows are the sim bridge's valves, encoders and MuJoCo physics with the real daemon, its limit layer, compensation and face keep-out.")
$PY -m learn.model_card "${args[@]}" --out policies/README.md
