#!/usr/bin/env bash
# DSAC-T at the paper's budget (DH + preview, the paper's reward, 5 × 10⁴ iterations) with the base settings of
# results/factors/table1-NAME.yaml (another observation scaling, or training start: results/factors/README.md,
# "The floor at 5 × 10⁴"), collected from the grid's run directories into results/NAME-5e4/; no figure is typed here.
#   results/factors/dsac-t-5e4.sh NAME [SEEDS] [GRID_DIR]     (defaults: 5 seeds, runs/table1-NAME)
#   ITERATIONS=25000 EVAL_EVERY=1250 results/factors/dsac-t-5e4.sh NAME ...   a grid of 2 gradient steps per iteration
#                                                             at the paper's 5e4 gradient steps (default 50000, 2500)
#   FIRST_SEED=5 results/factors/dsac-t-5e4.sh NAME 5           seeds 5-9 (a confirmation on fresh seeds)
#   FULL=1 results/factors/dsac-t-5e4.sh NAME [SEEDS]         Table I with all four algorithms and Table III, from
#                                                             runs/table1-NAME and runs/table3-NAME (missing runs named)
#   TABLE1=1 results/factors/dsac-t-5e4.sh NAME [SEEDS]       Table I with all four algorithms, without Table III
#                                                             (once a page holds more than DSAC-T, the plain call would
#                                                             drop the other algorithms' rows from its results.json)
# The grid (resumable; ~10 min a run on one torch thread, niced, one worker per spare core):
#   boomd sweep table1 --algos dsac-t --seeds 5 --iterations 50000 --eval-every 2500 \
#       --config results/factors/table1-NAME.yaml --out runs/table1-NAME --workers 2
set -euo pipefail
cd "$(dirname "$0")/../.."
NAME=${1:?usage: results/factors/dsac-t-5e4.sh NAME [SEEDS] [GRID_DIR]}
SEEDS=${2:-5}
GRID=${3:-runs/table1-$NAME}
OUT=results/$NAME-5e4
mkdir -p "$OUT"
SWEEP=(.venv/bin/boomd sweep --seeds "$SEEDS" --first-seed "${FIRST_SEED:-0}" --iterations "${ITERATIONS:-50000}" --eval-every "${EVAL_EVERY:-2500}" --config results/factors/table1-$NAME.yaml --collect)
# the runs this page already holds (from earlier sittings, whose run directories are gone) count too
[ -f "$OUT"/results.json ] && SWEEP+=(--reuse "$OUT"/results.json)
if [ "${FULL:-}" = 1 ]; then
  # Table III's grid (boomd sweep table3 ... --out runs/table3-NAME --reuse GRID/results.json) shares the
  # DH + preview runs with Table I: each collection takes the other's finished runs.
  T3=runs/table3-$NAME
  T3_SWEEP=("${SWEEP[@]}")
  [ -f "$GRID"/results.json ] && T3_SWEEP+=(--reuse "$GRID"/results.json)
  "${T3_SWEEP[@]}" table3 --out "$T3" > /dev/null
  "${SWEEP[@]}" table1 table3 --out "$GRID" --reuse "$T3"/results.json > /dev/null
elif [ "${TABLE1:-}" = 1 ]; then
  "${SWEEP[@]}" table1 --out "$GRID" > /dev/null
else
  "${SWEEP[@]}" table1 --algos dsac-t --out "$GRID" > /dev/null
fi
cp "$GRID"/tables.md "$GRID"/results.json "$GRID"/learning_curves.png "$OUT"/
echo "wrote $OUT/tables.md, results.json, learning_curves.png" >&2
