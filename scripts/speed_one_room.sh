#!/bin/bash
# The tables' speed check: one room over all 820 test trajectories of data/small at
# K = 1,000 with two worker processes, for every shipped PF-net and the experiments'
# HF networks (aim: 300 s each on this 2-core CPU). Run it on an otherwise idle machine.
# Usage: bash scripts/speed_one_room.sh [MODEL ...]   (default: all of them)
# Writes results/speed/one-room/NAME.json (pfnets evaluate's metrics; `seconds` is the
# run's time, model loading excluded), prints each run's wall time, then the table
# results/speed/one-room.md (scripts/speed_table.py).
set -euo pipefail
cd "$(dirname "$0")/.."
PFNETS=${PFNETS:-.venv/bin/pfnets}
DATA=${DATA:-data/small}
OUT=results/speed/one-room
M=results/experiments/models
if [ $# -eq 0 ]; then
  set -- staged-rgbd staged-depth staged-rgb staged-lidar staged-lidar-w
  for kind in staged e2e; do
    for s in rgbd depth rgb lidar lidar-w; do set -- "$@" "$M/hf-net-$kind-$s.pt"; done
  done
fi
mkdir -p "$OUT"
for model in "$@"; do
  name=$(basename "$model" .pt)
  start=$SECONDS
  "$PFNETS" evaluate --model "$model" --data "$DATA" --task one-room --workers 2 --json \
    > "$OUT/$name.json.tmp"
  mv "$OUT/$name.json.tmp" "$OUT/$name.json"
  echo "$name: wall $((SECONDS - start)) s"
done
.venv/bin/python scripts/speed_table.py
