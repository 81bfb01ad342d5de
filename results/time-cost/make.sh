#!/usr/bin/env bash
# The time cost (the precision issue's speed must-shows): the policy shipped before (v6) fine-tuned with a cost on
# the slowest joint's steps to go to a goal posture fixed at each reset (learn.bptt --time-weight). Not
# shipped: a measured step (results/time-cost/README.md).
#
# Training (from the repository root; each 2000 steps on one torch thread, 10-25 min on this 2-core machine;
# everything not named is v6's own training command, policies/training/hil-v6/run.json):
#   V6="--domain-randomization --dr-fraction 0.75 --compensation --previous-command --dr-deadband-gradient straight-through --precision-scale-mm 0.25 --face-weight 2.0 --sequential-fraction 0.8 --distance-weight 30 --init-from policies/alt/bptt-dh-preview-hil-v6.npz --iterations 2000 --eval-every 500"
#   python -m learn.bptt --out runs/time/t0.1 --seed 6 --lr 2e-4 $V6 --time-weight 0.1
#   python -m learn.bptt --out runs/time/t0.3 --seed 6 --lr 2e-4 $V6 --time-weight 0.3
#   python -m learn.bptt --out runs/time/t1.0 --seed 6 --lr 2e-4 $V6 --time-weight 1.0
#   python -m learn.bptt --out runs/time/t3.0 --seed 6 --lr 2e-4 $V6 --time-weight 3.0
#   python -m learn.bptt --out runs/time/ft-w1-h40 --seed 31 --lr 5e-4 --window 40 $V6 --time-weight 1.0
#   python -m learn.bptt --out runs/time/b-pm-w10 --seed 32 --lr 2e-4 $V6 --time-weight 10 --time-per-move --time-goal bound
#   (v6 now lives in policies/alt; the training runs recorded it at policies/, where it was shipped)
#   (the last two continue b-pm-w10: argparse takes the later --init-from and --iterations)
#   python -m learn.bptt --out runs/time/b-pm-w30 --seed 33 --lr 3e-4 $V6 --iterations 3000 --init-from results/time-cost/policies/b-pm-w10.npz --time-weight 30 --time-per-move --time-goal bound
#   python -m learn.bptt --out runs/time/b-pm-all --seed 34 --lr 3e-4 $V6 --init-from results/time-cost/policies/b-pm-w10.npz --time-weight 10 --time-every-joint 2.0 --time-per-move --time-goal bound
#   python -m learn.bptt --out runs/time/b-pm-w30-range --seed 35 --lr 2e-4 $V6 --iterations 1500 --init-from results/time-cost/policies/b-pm-w30.npz --time-weight 30 --time-per-move --time-goal bound --range-weight 0.2 --range-push-weight 1.0
#   (shipped as v7, now policies/alt/bptt-dh-preview-hil-v7.npz: the later --face-weight wins)
#   python -m learn.bptt --out runs/time/bf-w30-f10 --seed 36 --lr 2e-4 $V6 --init-from results/time-cost/policies/b-pm-w30.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 10.0
#   python -m learn.bptt --out runs/time/bn-w30 --seed 37 --lr 2e-4 $V6 --iterations 1500 --init-from results/time-cost/policies/b-pm-w30.npz --time-weight 30 --time-per-move --time-goal bound --near-fraction 0.5
#   (v7 again, at face weight 40 with the range costs: the face-gap study's f4 recipe on top of the time cost)
#   python -m learn.bptt --out runs/time/bf-w30-f40 --seed 38 --lr 2e-4 $V6 --iterations 1500 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 40.0 --range-weight 0.2 --range-push-weight 1.0
#   (v7 again, half of its sequential restarts replaying the slowest moves so far: learn.bptt --replay-fraction)
#   python -m learn.bptt --out runs/time/br-w30-r50 --seed 37 --lr 2e-4 $V6 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 10.0 --replay-fraction 0.5
#   (v7 again, learning from face-respecting moves near the bound beside its own cost: learn.face_bound demos, then --imitate;
#    the demonstrations: python -m learn.face_bound demos --pairs 96 --seed 7001 --factor 1.1 --iterations 600 --out runs/demos/p96-s7001.npz,
#    and the same with --seed 7002; each ~10 min, 82 of 96 moves found, ~11 500 steps)
#   python -m learn.bptt --out runs/time/bi-w30-i10 --seed 410 --lr 2e-4 $V6 --iterations 1500 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 10.0 --imitate runs/demos/p96-s7001.npz,runs/demos/p96-s7002.npz --imitate-weight 10
#   python -m learn.bptt --out runs/time/bi-w30-i40 --seed 440 --lr 2e-4 $V6 --iterations 1500 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 10.0 --imitate runs/demos/p96-s7001.npz,runs/demos/p96-s7002.npz --imitate-weight 40
#   (v7 again, its distance cost twice the larger of the two errors instead of their sum: learn.bptt --distance-form max)
#   python -m learn.bptt --out runs/time/bd-w30-max --seed 42 --lr 2e-4 $V6 --iterations 1500 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 10.0 --distance-form max
#   (v7 again, with a cost per step outside the 10 mm metric: learn.bptt --align-weight)
#   python -m learn.bptt --out runs/time/ba-w30-a100 --seed 43 --lr 2e-4 $V6 --iterations 1500 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 10.0 --align-weight 100
#   (v7 again, with a learned critic's value at each window's end: learn.bptt --value-weight. Both tries made v7
#    worse within a few hundred steps of the critic's warm-up and were stopped; neither is evaluated here. Their
#    logs: training/bv-w30-v1-stopped-log.csv, training/bv-w30-v2-stopped-log.csv.
#    v1, the value instead of the terminal cost, ungated (value_gate_mm did not exist then): from step 300 the
#    training episodes ended 100-200 mm off (v7: 1-2 mm); the in-training evaluation at 500: 7.6 / 9.2 mm, v7's own
#    fine-tune there 0.05 / 0.07. Stopped at 630.
#    v2, the value beside the terminal cost, gated at 20 mm, weight 0.3: episodes ending 24-38 mm off from step
#    400; at 500: 2.1 / 0.43 mm, 272 steps to align against 213. Stopped at 560.)
#   python -m learn.bptt --out runs/time/bv-w30-v1 --seed 50 --lr 2e-4 $V6 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 10.0 --terminal-weight 0 --value-weight 1 --value-gate-mm 0
#   python -m learn.bptt --out runs/time/bv-w30-v2 --seed 51 --lr 2e-4 $V6 --init-from policies/alt/bptt-dh-preview-hil-v7.npz --time-weight 30 --time-per-move --time-goal bound --face-observation --face-weight 10.0 --value-weight 0.3
#
# make.sh          export the runs (EVAL_RUNS: only these, default all), evaluate each (`boomd eval`: the 30-hole
#                  held-out plan sequential behind the limit layer and on the kinematic model, the 100-hole plan
#                  from home; the HIL demo, packaged output stage, lock step, keep-out on and off), write README.md
# make.sh --table  only rewrite README.md from the committed JSON files
# ONLY=hil make.sh only the HIL demos (EVAL_RUNS' committed policies; after a change to the daemon's finish stage)
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
D=results/time-cost
PLAN=results/hil/heldout-seed606-n30.yaml
RUNS=${RUNS:-"t0.1 t0.3 t1.0 t3.0 ft-w1-h40 b-pm-w10 b-pm-all b-pm-w30 b-pm-w30-range bf-w30-f10 bn-w30 bf-w30-f40 br-w30-r50 bi-w30-i10 bi-w30-i40 bd-w30-max ba-w30-a100"}
if [ "${1:-}" != "--table" ]; then
  export OMP_NUM_THREADS=1
  mkdir -p $D/policies $D/training $D/eval
  for r in ${EVAL_RUNS:-$RUNS}; do
    if [ -d runs/time/$r ]; then  # else the committed policy file (the run's directory stays on its machine)
      $PY -m boomd export runs/time/$r --out $D/policies/$r.npz > /dev/null
      cp runs/time/$r/log.csv $D/training/$r-log.csv
      cp runs/time/$r/run.json $D/training/$r-run.json
    fi
    spec=policy:$D/policies/$r.npz
    [ "$r" = v6 ] && spec=policy:policies/alt/bptt-dh-preview-hil-v6.npz  # v6: its HIL demos only (ONLY=hil EVAL_RUNS=v6)
    if [ "${ONLY:-}" != hil ]; then  # ONLY=hil: the HIL demos alone (what the daemon's finish stage changes)
      $PY -m boomd eval --plan $PLAN --controller $spec --start sequential --backend limited --quiet --json $D/eval/$r-limited.json > /dev/null
      $PY -m boomd eval --plan $PLAN --controller $spec --start sequential --quiet --json $D/eval/$r-sequential.json > /dev/null
      $PY -m boomd eval --plan policies/heldout-seed31415-n100.yaml --controller $spec --start home --quiet --json $D/eval/$r-home100.json > /dev/null
    fi
    for ko in true false; do
      $PY -m boomd demo --plan $PLAN --controller $spec --set output.keep_out=$ko --log-dir /tmp/time-cost-$r-$ko \
          --json $D/eval/$r-hil-keepout-$ko.json --quiet > /dev/null
    done
  done
fi
$PY - "$D" $RUNS <<'PYEOF' > $D/README.md
import json, sys
from pathlib import Path

d, runs = Path(sys.argv[1]), sys.argv[2:]
load = lambda p: json.loads(Path(p).read_text())  # noqa: E731
rows = {
    "v6": {"run": "policies/training/hil-v6/run.json", "limited": "results/face-gap/eval/v6-limited.json",
                     "sequential": "results/face-trade/v6-sequential.json", "home100": "policies/eval/v6-heldout-seed31415-home.json",
                     "on": "results/time-cost/eval/v6-hil-keepout-true.json", "off": "results/time-cost/eval/v6-hil-keepout-false.json"},
    "resolved-rate": {"run": None, "limited": "results/face-gap/eval/resolved-rate-limited.json",
                      "sequential": "results/face-trade/resolved-rate-sequential.json",
                      "home100": "policies/eval/heldout-seed31415-home-resolved-rate.json",
                      "on": "results/hil/resolved-rate-hil.json", "off": "results/hil/resolved-rate-nokeepout.json"},
}
for r in runs:
    rows[r] = {"run": d / f"training/{r}-run.json", "limited": d / f"eval/{r}-limited.json",
               "sequential": d / f"eval/{r}-sequential.json", "home100": d / f"eval/{r}-home100.json",
               "on": d / f"eval/{r}-hil-keepout-true.json", "off": d / f"eval/{r}-hil-keepout-false.json"}
data = {n: {k: (load(p) if p else None) for k, p in v.items()} for n, v in rows.items()}
SHORT = 50  # a hole whose bound is under this many steps counts as a short move below


def cost(n):
    if data[n]["run"] is None:
        return "-", "-"
    c = data[n]["run"]["config"]
    w = c.get("time_weight", 0.0)
    if not w:
        return "0", "-"
    how = [c.get("time_goal", "nearest")] + (["per move"] if c.get("time_per_move") else [])
    if c.get("face_observation") or c.get("face_weight", 2.0) != 2.0:
        how.append(("face gap observed, " if c.get("face_observation") else "") + f"face weight {c.get('face_weight', 2.0):g}")
    if c.get("near_fraction"):
        how.append(f"near moves {c['near_fraction']:g}")
    if c.get("replay_fraction"):
        how.append(f"slow moves replayed {c['replay_fraction']:g}")
    if c.get("distance_form", "sum") != "sum":
        how.append(f"distance cost: {c['distance_form']} of the two errors")
    if c.get("align_weight"):
        how.append(f"outside the 10 mm metric, weight {c['align_weight']:g}")
    if c.get("value_weight"):
        how.append(f"learned value at the window's end, weight {c['value_weight']:g}, γ {c['value_gamma']:g}, terminal weight {c['terminal_weight']:g}")
    if c.get("imitate_weight"):
        how.append(f"face-respecting moves imitated, weight {c['imitate_weight']:g}")
    if c.get("range_weight") or c.get("range_push_weight"):
        how.append(f"range {c.get('range_weight', 0):g}, push {c.get('range_push_weight', 0):g}")
    if c["window"] != 20 or c["lr"] != 2e-4:
        how.append(f"window {c['window']}, lr {c['lr']:g}")
    return f"{w:g}", ", ".join(how)


def ratio_split(r):
    """steps / bound over the short moves and over the rest (the mean is of per-hole ratios)."""
    short, long_ = [], []
    for h in r["holes"]:
        if h["steps_to_align"] is None or not h.get("time_optimal_steps"):
            continue
        (short if h["time_optimal_steps"] < SHORT else long_).append(h["steps_to_align"] / h["time_optimal_steps"])
    mean = lambda x: sum(x) / len(x) if x else float("nan")  # noqa: E731
    return f"{mean(short):.2f} ({len(short)}) / {mean(long_):.2f}"


def hole(r, hole_id):
    h = next(x for x in r["holes"] if x["id"] == hole_id)
    return max(h["current_mm"], h["preview_mm"])


def aligned(r):
    return f"{sum(bool(x.get('daemon_aligned')) for x in r['holes'])}/{len(r['holes'])}"


print("# The time cost (the precision issue: speed)\n")
print("Generated by `results/time-cost/make.sh` from the JSON files here (`--table`: this page only); no figure is typed.\n")
print("v6, the policy shipped before this study, reaches the 10 mm metric in about 2× the time-optimal bound through the HIL loop, against the")
print("target of 1.5× (results/hil). It is slow where a move is short, and where the time-optimal move uses the boom's")
print("redundancy differently from the policy's habit (on T018 it retracts the telescope and the feed extension, the slow")
print("joints, 140 mm past where it needs them, and comes back). Its training window is 20 steps (2 s), too short for the")
print("Cartesian costs to say that the slow joints must run from the first step. `learn.bptt --time-weight` adds the")
print("time-optimal problem's own cost to go: per step, the steps the slowest joint still needs at a_max to a goal posture")
print("fixed at each reset (`--time-goal nearest`: the bounded DLS answer nearest the start; `bound`: the time-optimal")
print("bound's posture), a soft max over joints, off within 20 mm of the hole; `--time-per-move` divides it by the move's")
print("length. Here v6 is fine-tuned with it (2000 steps each; make.sh lists the commands); bf-w30-f10 was shipped as v7 (below).\n")
print("Plans: `results/hil/heldout-seed606-n30.yaml` (30 held-out holes, each seek from where the last ended) and")
print("`policies/heldout-seed31415-n100.yaml` (100, from home). `limited`: `boomd eval --backend limited` (the kinematic")
print("model behind the packaged limit layer, no valves, no finish stage). HIL: `boomd demo`, the packaged output stage")
print("(finish stage, compensation), lock step, with the keep-out on and off (the policy alone at the face).")
print(f"steps / bound is the mean of per-hole ratios; split: holes whose bound is under {SHORT} steps (how many) / the rest.\n")
print("| policy | time weight | goal | limited: steps | × bound | short / other | T012 mm | kinematic: steps | × bound | face max mm "
      "| from home (100): ε mm | × bound | HIL keep-out on: steps | × bound | short / other | moving steps | ALIGNED | face max mm "
      "| HIL keep-out off: steps | × bound | ALIGNED | face max mm |")
print("|---|---:|---|---:|---:|---|---:|---:|---:|---:|---|---:|---:|---:|---|---:|---|---:|---:|---:|---|---:|")
for n, r in data.items():
    w, how = cost(n)
    lim, seq, h100, on, off = (r[k] for k in ("limited", "sequential", "home100", "on", "off"))
    sl, sq, sh, so, sf = (x["summary"] for x in (lim, seq, h100, on, off))
    print(f"| {n} | {w} | {how} | {sl['steps_to_align_mean']:.1f} | {sl['steps_ratio_to_bound_mean']:.2f} | {ratio_split(lim)} | "
          f"{hole(lim, 'T012'):.2f} | {sq['steps_to_align_mean']:.1f} | {sq['steps_ratio_to_bound_mean']:.2f} | "
          f"{sq['face_overshoot_mm_max']:.0f} | {sh['eps_current_mm']:.3f} / {sh['eps_preview_mm']:.3f} | "
          f"{sh['steps_ratio_to_bound_mean']:.3f} | {so['steps_to_align_mean']:.1f} | {so['steps_ratio_to_bound_mean']:.2f} | "
          f"{ratio_split(on)} | {so['moving_steps_integrated_mean']:.1f} | {aligned(on)} | {so['face_overshoot_mm_max']:.2f} | "
          f"{sf['steps_to_align_mean']:.1f} | {sf['steps_ratio_to_bound_mean']:.2f} | {aligned(off)} | {sf['face_overshoot_mm_max']:.0f} |")

tuned = list(runs)
v6, rr = data["v6"], data["resolved-rate"]
hs = lambda n, k: data[n][k]["summary"]  # noqa: E731
print("\nWhat it shows:\n")
t012 = [n for n in tuned if hole(data[n]["limited"], "T012") <= 0.5]
print(f"- Behind the limit layer, v6 ends T012 {hole(v6['limited'], 'T012'):.1f} mm off (in HIL the finish stage rescues it);"
      f" with the time cost {len(t012)} of {len(tuned)} fine-tunes reach it there"
      + (f" ({', '.join(t012)})" if t012 else "") + ".")
lost = [n for n in tuned if n not in t012]
if lost:
    print(f"  Those that do not ({', '.join(lost)}; goal: {', '.join(sorted({cost(n)[1].split(',')[0] for n in lost}))})"
          f" end it {min(hole(data[n]['limited'], 'T012') for n in lost):.1f}-{max(hole(data[n]['limited'], 'T012') for n in lost):.1f} mm off"
          " there; in HIL (keep-out on) "
          + ", ".join(f"{n} {'aligns' if next(x for x in data[n]['on']['holes'] if x['id'] == 'T012').get('daemon_aligned') else 'misses'} it"
                      for n in lost) + ".")
fast = min(tuned, key=lambda n: hs(n, "on")["steps_to_align_mean"])
fo = hs(fast, "on")
print(f"- In HIL (keep-out on) the mean steps to align go from v6's {hs('v6', 'on')['steps_to_align_mean']:.1f} to"
      f" {fo['steps_to_align_mean']:.1f} at best ({fast}; resolved-rate {hs('resolved-rate', 'on')['steps_to_align_mean']:.1f}),"
      f" its moving steps {fo['moving_steps_integrated_mean'] / hs('resolved-rate', 'on')['moving_steps_integrated_mean']:.2f}×"
      f" resolved-rate's (v6 {hs('v6', 'on')['moving_steps_integrated_mean'] / hs('resolved-rate', 'on')['moving_steps_integrated_mean']:.2f}×; target ≤ 1.1×);"
      f" its steps / bound is {fo['steps_ratio_to_bound_mean']:.2f} (v6 {hs('v6', 'on')['steps_ratio_to_bound_mean']:.2f}),"
      f" short moves / the rest {ratio_split(data[fast]['on'])} against v6's {ratio_split(v6['on'])}.")
kfast = min(tuned, key=lambda n: hs(n, "sequential")["steps_to_align_mean"])
print(f"- On the kinematic model (sequential) the fastest fine-tune takes {hs(kfast, 'sequential')['steps_to_align_mean']:.1f} steps"
      f" a hole on average ({kfast}; v6 {hs('v6', 'sequential')['steps_to_align_mean']:.1f}, resolved-rate"
      f" {hs('resolved-rate', 'sequential')['steps_to_align_mean']:.1f}), and from home on the 100-hole plan"
      f" {hs(kfast, 'home100')['steps_ratio_to_bound_mean']:.3f}× the bound (v6 {hs('v6', 'home100')['steps_ratio_to_bound_mean']:.3f}×).")
print(f"- The short moves (bound under {SHORT} steps) carry the mean of ratios: per hole, steps / bound in HIL (keep-out on):")
short_ids = sorted({h["id"] for n in data for h in data[n]["on"]["holes"] if (h.get("time_optimal_steps") or SHORT) < SHORT})
for hole_id in short_ids:
    cells = []
    for n in data:
        h = next(x for x in data[n]["on"]["holes"] if x["id"] == hole_id)
        cells.append(f"{n} {h['steps_to_align']}/{h['time_optimal_steps']}" if h["steps_to_align"] else f"{n} -")
    print(f"  - {hole_id}: " + ", ".join(cells))
best = min(tuned, key=lambda n: hs(n, "on")["steps_ratio_to_bound_mean"])
print(f"- The best steps / bound in HIL among the fine-tunes is {hs(best, 'on')['steps_ratio_to_bound_mean']:.2f} ({best}; v6"
      f" {hs('v6', 'on')['steps_ratio_to_bound_mean']:.2f}); the target is 1.5.")
closest = min(tuned, key=lambda n: max(x["face_overshoot_mm"] for x in data[n]["off"]["holes"]))
print(f"- Without the keep-out, the bit stays nearest the face plane in HIL with {closest}: at most"
      f" {max(x['face_overshoot_mm'] for x in data[closest]['off']['holes']):.1f} mm past it (target 0.5 mm), at"
      f" {hs(closest, 'on')['steps_to_align_mean']:.1f} steps to align with the keep-out on and {hs(closest, 'on')['steps_ratio_to_bound_mean']:.2f}× the bound.")
SHIPPED = "bf-w30-f10"  # v7, policies/alt/bptt-dh-preview-hil-v7.npz
face = lambda r: max(x["face_overshoot_mm"] for x in r["holes"])  # noqa: E731
if SHIPPED in data:
    s7, s6, rr_on = hs(SHIPPED, "on"), hs("v6", "on"), hs("resolved-rate", "on")
    every = all(all(x.get("daemon_aligned") for x in data[SHIPPED][k]["holes"]) for k in ("on", "off"))
    print(f"- Shipped as v7: {SHIPPED} (the face gap observed, face weight 10, on top of b-pm-w30). In HIL (keep-out on) it"
          f" aligns a hole in {s7['steps_to_align_mean']:.1f} steps against v6's {s6['steps_to_align_mean']:.1f} (resolved-rate"
          f" {rr_on['steps_to_align_mean']:.1f}), moving steps {s7['moving_steps_integrated_mean'] / rr_on['moving_steps_integrated_mean']:.2f}×"
          f" resolved-rate's, every hole ALIGNED with the keep-out on and off: {every}; without the keep-out its bit goes"
          f" {face(data[SHIPPED]['off']):.0f} mm past the face at most (v6 {face(data['v6']['off']):.0f} mm; kinematic, sequential"
          f" {face(data[SHIPPED]['sequential']):.0f} against {face(data['v6']['sequential']):.0f} mm). Its steps / bound is higher than"
          f" v6's ({s7['steps_ratio_to_bound_mean']:.2f} against {s6['steps_ratio_to_bound_mean']:.2f}; short moves / the rest"
          f" {ratio_split(data[SHIPPED]['on'])} against {ratio_split(data['v6']['on'])}).")
print("\nTraining logs and run metadata: `training/` (`<run>-log.csv`, `<run>-run.json`). Policies: `policies/`. Evaluations: `eval/`.")
PYEOF
echo "wrote $D/README.md" >&2
