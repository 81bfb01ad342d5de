#!/usr/bin/env bash
# What holds DSAC-T short of the hole at 5e4 iterations with the coarse scaling (results/factors/README.md,
# "The floor at 5 × 10⁴"): per final checkpoint of the coarse grids, the chatter columns of learn.chatter and the
# critic's view where the policy stops (the Q gain of a one-step move closing 5, 20 or 50 % of the remaining error,
# beside what holding it would be worth under the paper's reward). Writes results/factors/critic.md; measures only.
# The runs: the sweeps in results/coarse-5e4/README.md and results/coarse-near-5e4/README.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
OUT=results/factors/critic.md
export OMP_NUM_THREADS=1
rm -f $OUT
for grid in coarse coarse-near; do
  for s in 0 1 2 3 4; do
    $PY -m learn.chatter runs/table1-$grid/runs/dsac-t-dh-preview-s$s/checkpoints/iter_0050000.pt --label $grid-s$s --out $OUT > /dev/null
  done
done
echo "wrote $OUT" >&2
