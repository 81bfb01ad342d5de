#!/usr/bin/env bash
# The paper's learner through the whole pipeline (issue 14, item 4): the best finished DSAC-T run
# (DH + preview, the paper's reward, 5e4 iterations) of the Table I grid is exported, evaluated
# kinematically, and run through the HIL demo; Table II (`boomd bench baselines --controller …`) and
# the model card (policies/make-card.sh) then carry its rows.
#   policies/make-dsac-t.sh [GRID_DIR ...]  (default runs/table1-5e4, made by `boomd sweep table1 table3 --seeds 5`;
#                                           several grids: the best over all, e.g. runs/table1-5e4 runs/table1-centimetre)
# "Best" = the lowest final ε_current on the run's own 100 held-out targets (run.json, from the
# training command); no figure is typed here.
set -euo pipefail
cd "$(dirname "$0")/.."
GRIDS=("${@:-runs/table1-5e4}")
PY=.venv/bin/python
export OMP_NUM_THREADS=1 PATH="$PWD/.venv/bin:$PATH"
# The file's path is the HIL run list's (sim_bridge/hil_report.py DSAC_T): one place.
OUT=$($PY -c 'from sim_bridge.hil_report import DSAC_T; print(DSAC_T.removeprefix("policy:"))')
best=$($PY - "${GRIDS[@]}" <<'PYEOF'
import json, sys
from pathlib import Path
runs = []
for d in sorted(d for grid in sys.argv[1:] for d in (Path(grid) / "runs").glob("dsac-t-dh-preview-s*")):
    f = d / "run.json"
    if f.exists():
        r = json.loads(f.read_text())
        if r["iterations"] == 50000 and r["config"]["reward"] == "paper":
            runs.append((r["eval"]["current_mm"], r["eval"]["preview_mm"], str(d)))
if not runs:
    sys.exit(f"no finished 5e4-iteration DSAC-T DH+preview run under {', '.join(sys.argv[1:])}")
for c, p, d in runs:
    print(f"  {d}: {c:.1f} / {p:.1f} mm", file=sys.stderr)
print(min(runs)[2])
PYEOF
)
echo "best DSAC-T run: $best" >&2
boomd export "$best" --out "$OUT"
train=policies/training/dsac-t-dh-preview-5e4
mkdir -p "$train"
cp "$best"/{run.json,config.yaml,progress.csv,eval.csv,learning_curve.png} "$train"/
boomd eval --plan policies/heldout-seed31415-n100.yaml --controller "policy:$OUT" --quiet \
  --json policies/eval/dsac-t-heldout-seed31415-home.json > /dev/null
boomd eval --controller "policy:$OUT" --quiet --json policies/eval/dsac-t-default-plan-home.json > /dev/null
# Its HIL rows (the runs are listed in sim_bridge/hil_report.py), then the page.
cmds=$($PY -m sim_bridge.hil_report --commands | grep -F -- "policy:$OUT" || true)
[ -n "$cmds" ] || { echo "no HIL runs for $OUT in sim_bridge/hil_report.py" >&2; exit 1; }
while IFS= read -r cmd; do
  echo "+ $cmd" >&2
  bash -c "$cmd" < /dev/null
done <<< "$cmds"
$PY -m sim_bridge.hil_report --out results/hil/README.md
echo "next: Table II (the boomd bench baselines command in docs/results.md) and the model card (policies/make-card.sh)" >&2
