#!/bin/sh
# Policies without a clock: the same HMC recipe (from scratch, tiny) trained on event-driven
# multi-expert drawer demonstrations with and without --time-input, then evaluated over the
# same seeded trials. Every step resumes or is skipped when its output is there, so the
# script can be rerun after an interruption. Run from the repository root:
#     sh experiments/time_input/run.sh [WORK_FOLDER]
set -e
W=${1:-experiments/time_input/work}
HMC=${HMC:-.venv/bin/hmc}
T="--size tiny --batch-size 32 --lr 1e-3 --threads 1 --val-every 250 --save-every 250"
mkdir -p "$W"
[ -f "$W/demos.done" ] || {
    $HMC demos --task open_drawer --experts multi --variation seen --episodes 60 --out "$W/rec" \
        --workers 2 --seed 4000 --camera-every 20 --no-progress
    touch "$W/demos.done"
}
[ -f "$W/ds/meta.json" ] || $HMC data build "$W/rec" --successful-only --out "$W/ds" --chunk 16 --workers 2
# the two trainings side by side, one core each
$HMC train --dataset "$W/ds" --out "$W/clock" --stage scratch --steps 2500 --time-input --resume --quiet $T &
$HMC train --dataset "$W/ds" --out "$W/no_clock" --stage scratch --steps 2500 --resume --quiet $T
wait
$HMC eval --variants clock="$W/clock/best" no_clock="$W/no_clock/best" --tasks open_drawer --trials 15 \
    --workers 2 --max-seconds 20 --out experiments/time_input --resume
