#!/usr/bin/env bash
# How much of a learned controller's result is the training seed: train one residual kind on each
# path with training seeds 1 and 2 (seed 0 comes from reproduce_learning.sh) and run each model
# for MPPI seeds 0-2. The seed changes D_rand, the weight initialisation, the mini-batches and the
# MPPI noise of the aggregation rounds.
# Usage: bash experiments/reproduce_training_seeds.sh OUT KIND [TRAIN-FLAGS...]
set -euo pipefail
OUT=$1
KIND=$2
shift 2
MJX=${MJX:-.venv/bin/mjx-vehicle}
mkdir -p "$OUT"
for tseed in 1 2; do
  for path in ellipse sine figure8; do
    dir="$OUT/train/kinematic-$path-$KIND-t$tseed"
    [ -f "$dir/model.pt" ] || "$MJX" train --plant kinematic --path "$path" --residual "$KIND" --seed "$tseed" \
      --out "$dir" "$@" 2> "$OUT/train-$path-$KIND-t$tseed.log" &
    [ "$(jobs -r | wc -l)" -ge 2 ] && wait -n
  done
done
wait
for tseed in 1 2; do
  for path in ellipse sine figure8; do
    for seed in 0 1 2; do
      dir="$OUT/runs-t$tseed/kinematic-$path-$KIND-mppi-s$seed"
      [ -f "$dir/metrics.json" ] && continue
      "$MJX" run --plant kinematic --path "$path" --controller "$KIND-mppi" \
        --model "$OUT/train/kinematic-$path-$KIND-t$tseed/model.pt" --seed "$seed" --out "$dir" &
      [ "$(jobs -r | wc -l)" -ge 2 ] && wait -n
    done
  done
done
wait
for tseed in 1 2; do
  echo "training seed $tseed"
  .venv/bin/python -m experiments.summarize "$OUT/runs-t$tseed"
done | tee "$OUT/table-training-seeds.md"
