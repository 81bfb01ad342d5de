#!/usr/bin/env bash
# The two slew modes of the limit layer (`limits.slew`: per_joint, direction), for the shipped policy
# and resolved-rate, behind the limit layer alone (`boomd eval --backend limited`) and through the
# HIL loop (`boomd demo`, lock step). The per_joint HIL rows are results/hil's own runs (the packaged
# mode). Writes results/slew/README.md from the JSON files; --rerun first reruns this page's runs
# (~10 runs of under a minute each on an idle core).
#
# A policy trained behind the direction mode (v7 fine-tuned, as v7 was trained but for the slew mode; --train
# reruns it, ~10 min on an idle core, then exports it and runs its evaluations):
#   python -m learn.bptt --out runs/time/bs-w30-f10 --seed 420 --lr 2e-4 --domain-randomization --dr-fraction 0.75
#     --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25
#     --sequential-fraction 0.8 --distance-weight 30 --iterations 1500 --eval-every 500
#     --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound
#     --face-observation --face-weight 10.0 --set limits.slew=direction
# Decided before its evaluations ran: it would replace v7 only if, behind `direction`, its HIL steps / bound and its face
# overshoot with the keep-out off both fall below v7's (per_joint, results/hil) with the HIL accuracy targets kept.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
V7=policies/alt/bptt-dh-preview-hil-v7.npz  # the policy this page studies (shipped when it was made)
D=results/slew
PLAN=results/hil/heldout-seed606-n30.yaml
BS="--seed 420 --lr 2e-4 --domain-randomization --dr-fraction 0.75 --compensation --previous-command
    --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --sequential-fraction 0.8 --distance-weight 30
    --iterations 1500 --eval-every 500 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30
    --time-per-move --time-goal bound --face-observation --face-weight 10.0 --set limits.slew=direction"
if [ "${1:-}" = "--train" ]; then
  export OMP_NUM_THREADS=1
  [ -f runs/time/bs-w30-f10/run.json ] || $PY -m learn.bptt --out runs/time/bs-w30-f10 $BS --quiet
  mkdir -p $D/policies $D/training
  $PY -m boomd export runs/time/bs-w30-f10 --out $D/policies/bs-w30-f10.npz > /dev/null
  cp runs/time/bs-w30-f10/log.csv $D/training/bs-w30-f10-log.csv
  cp runs/time/bs-w30-f10/run.json $D/training/bs-w30-f10-run.json
fi
if [ "${1:-}" = "--rerun" ] || [ "${1:-}" = "--train" ]; then
  export OMP_NUM_THREADS=1
  BSP=policy:$D/policies/bs-w30-f10.npz
  $PY -m boomd eval --plan $PLAN --controller $BSP --start sequential --backend limited --quiet \
      --set limits.slew=direction --json $D/bs-w30-f10-direction-limited.json > /dev/null
  $PY -m boomd eval --plan policies/heldout-seed31415-n100.yaml --controller $BSP --start home --quiet \
      --json $D/bs-w30-f10-home100.json > /dev/null
  for ko in true false; do
    $PY -m boomd demo --plan $PLAN --controller $BSP --set limits.slew=direction --set output.keep_out=$ko \
        --log-dir /tmp/slew-bs-$ko --json $D/bs-w30-f10-hil-keepout-$ko-direction.json --quiet > /dev/null
  done
fi
if [ "${1:-}" = "--rerun" ]; then
  export OMP_NUM_THREADS=1
  for c in policy-default=policy:$V7 resolved-rate=resolved-rate; do  # the files keep v7's name of then
    for m in per_joint direction; do
      $PY -m boomd eval --plan $PLAN --controller ${c#*=} --start sequential --backend limited --quiet \
          --set limits.slew=$m --json $D/${c%%=*}-$m-limited.json > /dev/null
    done
  done
  $PY -m boomd demo --plan $PLAN --controller policy:$V7 --set limits.slew=direction \
      --log-dir /tmp/slew-policy-hil --json $D/policy-default-hil-direction.json --quiet > /dev/null
  $PY -m boomd demo --plan $PLAN --controller policy:$V7 --set output.keep_out=false --set limits.slew=direction \
      --log-dir /tmp/slew-policy-nokeepout --json $D/policy-default-nokeepout-direction.json --quiet > /dev/null
  $PY -m boomd demo --plan $PLAN --controller resolved-rate --set limits.slew=direction \
      --log-dir /tmp/slew-rr-hil --json $D/resolved-rate-hil-direction.json --quiet > /dev/null
fi
$PY - <<'PYEOF' > $D/README.md
import json
from pathlib import Path

from sim_bridge.hil_report import TARGETS

D, H = Path("results/slew"), Path("results/hil")
rows = [  # (controller, where, mode, file)
    ("policy:default", "limited", "per_joint", D / "policy-default-per_joint-limited.json"),
    ("policy:default", "limited", "direction", D / "policy-default-direction-limited.json"),
    ("resolved-rate", "limited", "per_joint", D / "resolved-rate-per_joint-limited.json"),
    ("resolved-rate", "limited", "direction", D / "resolved-rate-direction-limited.json"),
    ("policy:default", "HIL", "per_joint", D / "policy-default-hil-per_joint.json"),  # results/hil's, when v7 was shipped
    ("policy:default", "HIL", "direction", D / "policy-default-hil-direction.json"),
    ("policy:default", "HIL, keep-out off", "per_joint", D / "policy-default-nokeepout-per_joint.json"),
    ("policy:default", "HIL, keep-out off", "direction", D / "policy-default-nokeepout-direction.json"),
    ("resolved-rate", "HIL", "per_joint", H / "resolved-rate-hil.json"),
    ("resolved-rate", "HIL", "direction", D / "resolved-rate-hil-direction.json"),
    ("policy:default", "kinematic, 100 holes from home", "-", Path("results/time-cost/eval/bf-w30-f10-home100.json")),
    ("bs-w30-f10", "limited", "direction", D / "bs-w30-f10-direction-limited.json"),
    ("bs-w30-f10", "HIL", "direction", D / "bs-w30-f10-hil-keepout-true-direction.json"),
    ("bs-w30-f10", "HIL, keep-out off", "direction", D / "bs-w30-f10-hil-keepout-false-direction.json"),
    ("bs-w30-f10", "kinematic, 100 holes from home", "-", D / "bs-w30-f10-home100.json"),
]
rows = [r for r in rows if r[0] != "bs-w30-f10" or r[3].exists()]  # before --train has run
print("# The slew limit per joint or along the change (`limits.slew`)\n")
print("Generated by `results/slew/make.sh` from the JSON files named in the table; no figure is typed.\n")
print("`policy:default` here is v7, the policy shipped when this page was made (now `policies/alt/bptt-dh-preview-hil-v7.npz`).\n")
print("The limit layer bounds each sent rate's change per cycle to a_max / `limits.ramp_time_s` · dt. `per_joint` (the")
print("packaged mode) clips each joint's change alone: where a move asks a big prismatic change and small revolute ones, the")
print("prismatic one is clipped and the revolute ones pass, so the bit's path turns away from the one asked. `direction`")
print("scales the whole change by the one factor that brings every joint inside its step (`boomd/limits.py`, `slew_limit`).")
print("Plan: `results/hil/heldout-seed606-n30.yaml`, 30 held-out holes, each seek from where the last ended. `limited`:")
print("`boomd eval --backend limited --set limits.slew=MODE` (the kinematic model behind the limit layer, no valves, no finish")
print("stage). HIL: `boomd demo --set limits.slew=MODE`, the packaged output stage (finish stage, compensation, keep-out")
print("unless off), bridge as specified, lock step. steps / bound is the mean of per-hole ratios.\n")
print("| controller | where | slew | ε_current mm | ε_preview mm | max mm | steps to align | steps / bound | face overshoot max mm | moving steps | sign reversals per joint and hole | file |")
print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
got = {}
for controller, where, mode, path in rows:
    data = json.loads(path.read_text())
    s = data["summary"]
    got[controller, where, mode] = {**s, "holes_detail": data["holes"]}
    rev = sum(s["sign_reversals_per_joint_mean"]) / len(s["sign_reversals_per_joint_mean"])
    print(f"| `{controller}` | {where} | `{mode}` | {s['eps_current_mm']:.3g} | {s['eps_preview_mm']:.3g} | "
          f"{max(s['eps_current_mm_max'], s['eps_preview_mm_max']):.3g} | {s['steps_to_align_mean']:.1f} | "
          f"{s['steps_ratio_to_bound_mean']:.2f} | {s['face_overshoot_mm_max']:.3g} | {s['moving_steps_integrated_mean']:.1f} | "
          f"{rev:.1f} | `{path}` |")


def change(controller, where, key):
    a, b = got[controller, where, "per_joint"][key], got[controller, where, "direction"][key]
    return f"{a:.3g} → {b:.3g}"


def went(controller, where, key):
    """'falls' / 'rises' / 'stays' from per_joint to direction: the words follow the figures."""
    a, b = got[controller, where, "per_joint"][key], got[controller, where, "direction"][key]
    return "falls" if b < a else "rises" if b > a else "stays"


def reversals(controller, where, mode):
    r = got[controller, where, mode]["sign_reversals_per_joint_mean"]
    return sum(r) / len(r)


print("\nWhat it shows (per_joint → direction):\n")
P, L, H, HO = "policy:default", "limited", "HIL", "HIL, keep-out off"
print(f"- Behind the limit layer alone v7's face overshoot {went(P, L, 'face_overshoot_mm_max')} "
      f"({change(P, L, 'face_overshoot_mm_max')} mm) and its steps / bound {went(P, L, 'steps_ratio_to_bound_mean')} "
      f"({change(P, L, 'steps_ratio_to_bound_mean')}).")
print(f"- Through the HIL loop, with the keep-out off, its face overshoot {went(P, HO, 'face_overshoot_mm_max')} "
      f"({change(P, HO, 'face_overshoot_mm_max')} mm) and its steps / bound {went(P, HO, 'steps_ratio_to_bound_mean')} "
      f"({change(P, HO, 'steps_ratio_to_bound_mean')}); with the packaged output stage steps / bound "
      f"{went(P, H, 'steps_ratio_to_bound_mean')} ({change(P, H, 'steps_ratio_to_bound_mean')}) and ε "
      f"{change(P, H, 'eps_current_mm')} / {change(P, H, 'eps_preview_mm')} mm. Between the limited and the HIL rows the valves,"
      " the encoders, the finish stage, the compensation and the keep-out all differ; which of them decides this is not"
      " measured here.")
print(f"- Resolved-rate in HIL: sign reversals per joint and hole {reversals('resolved-rate', H, 'per_joint'):.1f} → "
      f"{reversals('resolved-rate', H, 'direction'):.1f}, steps / bound {change('resolved-rate', H, 'steps_ratio_to_bound_mean')}, "
      f"ε {change('resolved-rate', H, 'eps_current_mm')} / {change('resolved-rate', H, 'eps_preview_mm')} mm; where in the seek the"
      " reversals come was not looked at.")
if ("bs-w30-f10", "HIL", "direction") in got and ("bs-w30-f10", "HIL, keep-out off", "direction") in got:
    v7, bs = got["policy:default", "HIL", "per_joint"], got["bs-w30-f10", "HIL", "direction"]
    v7_off, bs_off = got["policy:default", "HIL, keep-out off", "per_joint"], got["bs-w30-f10", "HIL, keep-out off", "direction"]
    faster = bs["steps_ratio_to_bound_mean"] < v7["steps_ratio_to_bound_mean"]
    safer = bs_off["face_overshoot_mm_max"] < v7_off["face_overshoot_mm_max"]
    t = TARGETS  # the precision issue's HIL targets (sim_bridge.hil_report)
    accurate = (bs["eps_current_mm"] <= t["eps_current_mm"] and bs["eps_preview_mm"] <= t["eps_preview_mm"]
                and max(bs["eps_current_mm_max"], bs["eps_preview_mm_max"]) <= t["worst_mm"]
                and all(h["daemon_aligned"] for h in bs["holes_detail"]))  # the daemon ALIGNED at precision
    print(f"- Trained behind `direction` (bs-w30-f10, v7 fine-tuned; `--train`), against v7 behind `per_joint`: HIL steps / bound "
          f"{v7['steps_ratio_to_bound_mean']:.2f} → {bs['steps_ratio_to_bound_mean']:.2f}, face overshoot with the keep-out off "
          f"{v7_off['face_overshoot_mm_max']:.3g} → {bs_off['face_overshoot_mm_max']:.3g} mm, HIL ε {bs['eps_current_mm']:.3g} / "
          f"{bs['eps_preview_mm']:.3g} mm. The rule set before its evaluations ran (both lower, accuracy targets kept): "
          + ("met." if faster and safer and accurate else "not met" + "".join(
              f"; {what}" for ok, what in ((faster, "steps / bound not below v7's"), (safer, "face overshoot not below v7's"),
                                           (accurate, "HIL accuracy targets missed"))
              if not ok) + "; v7 stayed shipped."))
print("\nThe packaged file keeps `slew: per_joint`; `direction` stays a configuration choice (`limits.slew`; the trainer runs")
print("the same `boomd.limits.bound`, `learn.bptt --set limits.slew=direction`). Kinematic rows: `boomd eval` from home on")
print("`policies/heldout-seed31415-n100.yaml`, no limit layer, so the slew mode does not enter.")
PYEOF
echo wrote $D/README.md
