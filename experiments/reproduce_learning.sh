#!/usr/bin/env bash
# Reproduces docs/results.md: on the kinematic plant with the default disturbance, train each
# residual kind on each path (quick preset), then run every controller for seeds 0-2.
# (icode-time is not the paper's method: ICODE with a time input, a probe of how much of δ(t)
# a state-only residual misses.)
# Usage: bash experiments/reproduce_learning.sh [OUT=runs/learning] [PLANT=kinematic] [TRAIN-FLAGS...]
# TRAIN-FLAGS go to every `train` (e.g. --set 'residual.features=["xy","heading"]'); the runs take
# the residual from the checkpoint. KINDS and CONTROLLERS (space-separated) narrow an ablation.
set -euo pipefail
OUT=${1:-runs/learning}
PLANT=${2:-kinematic}
shift $(( $# < 2 ? $# : 2 ))
MJX=${MJX:-.venv/bin/mjx-vehicle}
KINDS=${KINDS:-icode node mlp icode-time}
CONTROLLERS=${CONTROLLERS:-mppi dob-mppi oracle-mppi icode-mppi node-mppi mlp-mppi icode-time-mppi}
mkdir -p "$OUT"
for path in ellipse sine figure8; do
  for kind in $KINDS; do
    [ -f "$OUT/train/$PLANT-$path-$kind/model.pt" ] || \
      "$MJX" train --plant "$PLANT" --path "$path" --residual "$kind" --out "$OUT/train/$PLANT-$path-$kind" "$@" \
        2> "$OUT/train-$PLANT-$path-$kind.log" &
  done
  wait
done
for path in ellipse sine figure8; do
  for seed in 0 1 2; do
    for ctrl in $CONTROLLERS; do
      dir="$OUT/runs/$PLANT-$path-$ctrl-s$seed"
      [ -f "$dir/metrics.json" ] && continue
      model=()  # a learned controller KIND-mppi takes the model trained for KIND, when there is one
      ckpt="$OUT/train/$PLANT-$path-${ctrl%-mppi}/model.pt"
      [ -f "$ckpt" ] && model=(--model "$ckpt")
      "$MJX" run --plant "$PLANT" --path "$path" --controller "$ctrl" "${model[@]}" --seed "$seed" --out "$dir" &
      [ "$(jobs -r | wc -l)" -ge 2 ] && wait -n
    done
  done
done
wait
.venv/bin/python -m experiments.summarize "$OUT/runs" | tee "$OUT/table.md"
