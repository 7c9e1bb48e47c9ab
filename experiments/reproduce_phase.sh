#!/usr/bin/env bash
# The transfer check of docs/results.md: the models trained by reproduce_learning.sh (under δ(t) with
# phase 0) run against *other* disturbance realisations — seed s draws a random phase for each
# component (disturbance.random_phase = true) — beside the controllers that learn nothing.
# Usage: bash experiments/reproduce_phase.sh [OUT=runs/learning] [PLANT=kinematic]  (CONTROLLERS narrows it)
set -euo pipefail
OUT=${1:-runs/learning}
PLANT=${2:-kinematic}
MJX=${MJX:-.venv/bin/mjx-vehicle}
CONTROLLERS=${CONTROLLERS:-mppi dob-mppi oracle-mppi icode-mppi node-mppi mlp-mppi icode-time-mppi}
for path in ellipse sine figure8; do
  for seed in 0 1 2; do
    for ctrl in $CONTROLLERS; do
      dir="$OUT/runs-phase/$PLANT-$path-$ctrl-s$seed"
      [ -f "$dir/metrics.json" ] && continue
      model=()  # a learned controller KIND-mppi takes the model trained for KIND, when there is one
      ckpt="$OUT/train/$PLANT-$path-${ctrl%-mppi}/model.pt"
      [ -f "$ckpt" ] && model=(--model "$ckpt")
      "$MJX" run --plant "$PLANT" --path "$path" --controller "$ctrl" "${model[@]}" --seed "$seed" \
        --set disturbance.random_phase=true --out "$dir" &
      [ "$(jobs -r | wc -l)" -ge 2 ] && wait -n
    done
  done
done
wait
.venv/bin/python -m experiments.summarize "$OUT/runs-phase" | tee "$OUT/table-phase.md"
