#!/usr/bin/env bash
# Writes results/hil/README.md from the committed HIL JSON files (no figure is typed here).
# --rerun: first rerun every HIL run the page lists (lock step, single-threaded; ~1 min each).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
if [ "${1:-}" = "--rerun" ]; then
  export OMP_NUM_THREADS=1 PATH="$PWD/.venv/bin:$PATH"
  $PY -m sim_bridge.hil_report --commands | while IFS= read -r cmd; do
    echo "+ $cmd" >&2
    bash -c "$cmd"
  done
fi
$PY -m sim_bridge.hil_report --out results/hil/README.md
