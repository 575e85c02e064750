#!/usr/bin/env bash
# Reproduce one row of the sim-to-real table: generate a synthetic training set and a held-out
# synthetic test set with one generator config, train with one training config, and evaluate on
# anti_uav410/val, the EO sample and the held-out synthetic set (FDE ratios vs the Kalman filter).
#   bash scripts/sim2real.sh SYNTH_NAME TRAIN_NAME [SEED] [DATA_ROOT]
# SYNTH_NAME: config/experiments/synth_<name>.yaml ("paper" = built-in defaults);
# TRAIN_NAME: config/experiments/train_<name>.yaml. Never trains on real data.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
synth=$1; train=$2; seed=${3:-0}; data=${4:-$root/../shared/data}
out=${SIM2REAL_OUT:-$root/out/sim2real}/${synth}_${train}_s${seed}
bin=$root/.venv/bin
export OPENBLAS_NUM_THREADS=1
config=()
[ "$synth" = paper ] || config=(--config "$root/config/experiments/synth_$synth.yaml")
mkdir -p "$out"
"$bin/uav-synth" generate --count 1000 --seed $((1000 + seed)) "${config[@]}" --out "$out/train_data" --overwrite --no-progress
"$bin/uav-synth" generate --count 200 --seed $((2000 + seed)) "${config[@]}" --out "$out/test_data" --overwrite --no-progress
"$bin/uav-predict" train --data "$out/train_data" --out "$out/model" --seed "$seed" \
  --config "$root/config/experiments/train_$train.yaml"
models=rnn_mdn,kalman_cv,linear,last_point
"$bin/uav-predict" evaluate --annotations "$data/anti_uav410/val" --out "$out/eval_val" --model "$out/model" --models $models
"$bin/uav-predict" evaluate --annotations "$data/anti_uav_rgbt_sample/20190925_213001_1_2/RGB_label.json" --out "$out/eval_eo" --model "$out/model" --models $models
"$bin/uav-predict" evaluate --annotations "$out/test_data" --out "$out/eval_synth" --model "$out/model" --models $models
"$bin/uav-predict" ratios "$out/eval_val" "$out/eval_eo" "$out/eval_synth"
