#!/usr/bin/env bash
# What sets DSAC-T's error floor at 5e4 iterations (results/factors/README.md, "The floor"): the deterministic
# command's chatter, per network, from the runs' checkpoints, and the last 10 000 iterations of seed 0 again with
# one change each (learn.chatter --continue-to). Writes results/factors/chatter.md.
# The runs (git-ignored, ~10 min each on one torch thread; started again they continue or are taken as finished):
#   boomd train --algo dsac-t --seed 0 --out runs/dsac/base-s0
#   boomd train --algo dsac-t --seed 1 --out runs/dsac/base-s1
#   boomd train --algo dsac-t --seed 0 --scaling paper --out runs/dsac/paper-s0
#   boomd train --algo dsac-t --seed 0 --scaling centimetre --out runs/dsac/cm-s0
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
OUT=results/factors/chatter.md
export OMP_NUM_THREADS=1
for run in "0 base-s0 precision" "1 base-s1 precision" "0 paper-s0 paper" "0 cm-s0 centimetre"; do
  set -- $run
  $PY -m boomd train --algo dsac-t --seed $1 --scaling $3 --out runs/dsac/$2 --quiet
done
rm -f $OUT
C=runs/dsac/base-s0/checkpoints
$PY -m learn.chatter $C/iter_0040000.pt $C/iter_0050000.pt runs/dsac/base-s1/checkpoints/iter_0050000.pt \
    runs/dsac/paper-s0/checkpoints/iter_0050000.pt runs/dsac/cm-s0/checkpoints/iter_0050000.pt --out $OUT
for change in target_entropy=-4 target_entropy=-16 lr=1e-4 batch_size=1024 grad_steps_per_iter=4; do
  $PY -m learn.chatter $C/iter_0040000.pt --continue-to 50000 --set $change --out $OUT
done
# The coarse scaling's grid (results/factors/dsac-t-5e4.sh coarse 5; its runs from the sweep in that script)
for s in 0 1 2 3 4; do
  $PY -m learn.chatter runs/table1-coarse/runs/dsac-t-dh-preview-s$s/checkpoints/iter_0050000.pt --label coarse-s$s --out $OUT
done
