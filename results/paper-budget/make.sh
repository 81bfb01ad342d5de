#!/usr/bin/env bash
# The paper's Table I and Table III at the paper's budget (5 × 10⁴ iterations, 5 seeds, one torch
# thread per run), collected from the grid's run directories; no figure is typed here.
# The grid itself (resumable; run it again to continue, finished runs are kept; --reuse takes the
# runs already committed here, whose run directories were on another machine):
#   boomd sweep table1 table3 --seeds 5 --iterations 50000 --workers 1 --out runs/table1-5e4 \
#       --reuse results/paper-budget/results.json
#   results/paper-budget/make.sh [GRID_DIR]
set -euo pipefail
cd "$(dirname "$0")/../.."
GRID=${1:-runs/table1-5e4}
.venv/bin/boomd sweep table1 table3 --seeds 5 --iterations 50000 --collect --out "$GRID" \
    --reuse results/paper-budget/results.json > /dev/null
cp "$GRID"/tables.md "$GRID"/results.json "$GRID"/learning_curves.png results/paper-budget/
echo "wrote results/paper-budget/tables.md, results.json, learning_curves.png" >&2
