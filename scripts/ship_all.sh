#!/usr/bin/env bash
# Remake every shipped model of the staged recipe on the current house generation, from a
# fresh `small` dataset, by the recorded recipes (results/levers.md), resumably.
#
#   bash scripts/ship_all.sh            # everything not yet done
#   ONLY=staged-lidar-w bash scripts/ship_all.sh   # one model (and what it needs; two
#                                                  # ONLY runs may go side by side)
#
# Each step (data, a training stage, a tuning-and-shipping run) is done once: a step
# that finished leaves runs/ship/.done/<step>; a training stage that was stopped goes on
# from its checkpoint (`pfnets train --resume`). The likelihood factors are tuned on the
# valid split (100-step trajectories) and the test split is read once per model, by
# ship_tuned.py at the end of its recipe. Every step's wall-clock seconds go to
# results/ship-all/times.tsv, so a model's time is the sum of its stages' (its card
# states it). One torch thread per stage, as the recipes were timed.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
# One numba thread too: two ONLY runs side by side with numba's default (a thread per
# core) oversubscribe the cores, and a training beside an evaluation ran 6x slower.
export NUMBA_NUM_THREADS=1
PF=${PFNETS:-.venv/bin/pfnets}
PY=${PYTHON:-.venv/bin/python}
DATA=${DATA:-data/small}
RUNS=${RUNS:-runs/ship}
TIMES=results/ship-all/times.tsv
ONLY=${ONLY:-all}
mkdir -p "$RUNS/.done" results/ship-all

# step NAME CMD...: run CMD once, record its seconds.
step() {
    local name=$1
    shift
    if [ -e "$RUNS/.done/$name" ]; then
        echo "== $name: done before"
        return
    fi
    echo "== $name: $*"
    local start
    start=$(date +%s)
    "$@"
    printf '%s\t%s\t%s\n' "$name" "$(($(date +%s) - start))" "$*" >>"$TIMES"
    touch "$RUNS/.done/$name"
}

# train OUT ARGS...: a training stage into OUT, resumed from its checkpoint if stopped.
train() {
    local out=$1
    shift
    if [ -e "$out/checkpoint.pt" ]; then
        "$PF" train --out "$out" --resume
    else
        "$PF" train --data "$DATA" --out "$out" "$@"
    fi
}

# ship NAME RUN GRID TRAJECTORIES: tune on valid, ship, evaluate on test.
ship() {
    "$PY" scripts/ship_tuned.py "$1" "$2" --valid "$DATA" --test "$DATA" --tune-trajectories 50 \
        --grid "observation_scale=$3" --tasks tracking,one-room --one-room-trajectories "$4" \
        --tracking-trajectories 820
}

wants() { [ "$ONLY" = all ] || [ "$ONLY" = "$1" ]; }

step data "$PF" data generate --preset small --out "$DATA" --workers 2

# The walls-only LIDAR's stages: every PF-net of the recipe starts from their map side.
L=$RUNS/lidar-w
if [ "$ONLY" = all ] || [[ "$ONLY" == staged-* ]]; then
    step lidar-w-1a train "$L-scratch" --config configs/pfnet-fast-lidar-w-scratch.yaml
    step lidar-w-1b train "$L-frames" --config configs/pfnet-fast-lidar-w-frames.yaml \
        "init_from=[$L-scratch/model.pt]"
fi
if wants staged-lidar-w; then
    step lidar-w-1c train "$L-1c" --config configs/pfnet-fast-lidar-w-frames.yaml \
        "init_from=[$L-frames/model.pt]" lr=1e-4 epoch_batches=1200 seed=1
    step ship-staged-lidar-w ship staged-lidar-w "$L-1c" 0.02,0.05,0.1 820
fi
if wants staged-lidar; then
    step lidar-frames train "$RUNS/lidar-frames" --config configs/pfnet-fast-lidar-frames.yaml \
        "init_from=[$L-frames/model.pt]"
    step ship-staged-lidar ship staged-lidar "$RUNS/lidar-frames" 0.1,0.2,0.5 820
fi
for cam in depth rgb rgbd; do
    if wants "staged-$cam" || wants "floorplan-depth-$cam"; then
        step "fpd-$cam" train "$RUNS/fpd-$cam" --config "configs/floorplan-depth-$cam.yaml"
    fi
    # RGB-D's front end is staged-rgbd's part only: no floor-plan-depth RGB-D model ships.
    if [ "$cam" != rgbd ] && wants "floorplan-depth-$cam"; then
        step "ship-floorplan-depth-$cam" "$PY" scripts/ship_tuned.py "floorplan-depth-$cam" \
            "$RUNS/fpd-$cam" --valid "$DATA" --test "$DATA" --tune-trajectories 100 \
            --grid scale_floor=0,0.3,0.6 ray_weight=0.005,0.01,0.02 z_rand=0.05 \
            --tasks one-room,tracking --one-room-trajectories 820 --tracking-trajectories 820
    fi
    if wants "staged-$cam"; then
        step "$cam-frames" train "$RUNS/$cam-frames" --config "configs/pfnet-fast-$cam-frames.yaml" \
            "init_from=[$L-frames/model.pt,$RUNS/fpd-$cam/model.pt]"
        step "ship-staged-$cam" ship "staged-$cam" "$RUNS/$cam-frames" 0.05,0.1,0.2,0.5 200
    fi
done
# The shipped models' index (names, kinds, sensors), read without torch.
"$PY" -c "from pfnets.localization.model import write_model_index; print(write_model_index())"
echo "== times (seconds per step): $TIMES"
