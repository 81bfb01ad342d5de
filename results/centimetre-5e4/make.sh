#!/usr/bin/env bash
# DSAC-T at the paper's budget (DH + preview, the paper's reward, 5 × 10⁴ iterations, 5 seeds) with the
# centimetre observation scaling (results/factors/README.md, "The floor at 5 × 10⁴"), collected from the grid's
# run directories; no figure is typed here.
# The grid (resumable; ~10 min a run on one torch thread, niced, one worker per spare core):
#   boomd sweep table1 --algos dsac-t --seeds 5 --iterations 50000 --eval-every 2500 \
#       --config results/factors/table1-centimetre.yaml --out runs/table1-cm --workers 2
#   results/centimetre-5e4/make.sh [GRID_DIR]
set -euo pipefail
cd "$(dirname "$0")/../.."
GRID=${1:-runs/table1-cm}
.venv/bin/boomd sweep table1 --algos dsac-t --seeds 5 --iterations 50000 --eval-every 2500 \
    --config results/factors/table1-centimetre.yaml --collect --out "$GRID" > /dev/null
cp "$GRID"/tables.md "$GRID"/results.json "$GRID"/learning_curves.png results/centimetre-5e4/
echo "wrote results/centimetre-5e4/tables.md, results.json, learning_curves.png" >&2
