#!/usr/bin/env bash
# Is the last centimetre lost to the online actor's weight noise (results/factors/README.md, "Averaged actor")?
# From coarse-near seed 0's final checkpoint (5e4 iterations), 5000 more iterations four ways, each row measured
# by learn.chatter on the 100 held-out targets: at the paper's lr 1e-3 (the change-free continuation), at lr 1e-4
# (smaller steps, less noise), and at lr 1e-3 with the actor's weights averaged over about 1000 or 2500
# iterations (actor_average_iterations; the `actor_average` rows). Writes results/factors/average.md.
# The run: the sweep in results/coarse-near-5e4/README.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
OUT=results/factors/average.md
CKPT=runs/table1-coarse-near/runs/dsac-t-dh-preview-s0/checkpoints/iter_0050000.pt
export OMP_NUM_THREADS=1
rm -f $OUT
for change in lr=1e-3 lr=1e-4 actor_average_iterations=1000 actor_average_iterations=2500; do
  $PY -m learn.chatter $CKPT --continue-to 55000 --set $change --label "coarse-near-s0 + 5000, $change" --out $OUT > /dev/null
done
echo "wrote $OUT" >&2
