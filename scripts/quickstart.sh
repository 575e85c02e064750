#!/usr/bin/env bash
# The main job on defaults: set up .venv, generate a synthetic dataset and draw it, run the
# predictor node graph on a committed sample bag of real Anti-UAV annotations with the default
# model, and print the FDE table. Outputs go to out/ (or $UAV_TRAJ_OUT).
#   TRAIN=1 bash scripts/quickstart.sh   also trains a model on the generated data the way the
#                                        default model was trained (three members of the
#                                        recipe, two at a time, and a label-styles expert),
#                                        groups them into its two experts and uses it.
#   ANNOTATIONS=DIR bash scripts/quickstart.sh   scores every model offline on those Anti-UAV
#   annotations too (default: ../shared/data/anti_uav410/val when it exists).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/setup.sh
out=${UAV_TRAJ_OUT:-out}
bin=.venv/bin
mkdir -p "$out"

echo "== 1/5 generate 1000 synthetic trajectories (the preset the default model was trained on)"
"$bin/uav-synth" generate --count 1000 --seed 7 --config config/defaults/synth.yaml \
  --out "$out/synth" --overwrite
echo "== 2/5 draw them"
"$bin/uav-synth" plot "$out/synth" --out "$out/synth_plots"

model_args=()
if [ "${TRAIN:-0}" = 1 ]; then
  echo "== 3/5 train the default model's members on them and group them into its experts"
  # A second run continues (or, when finished, keeps) the members of the first: the data
  # above is the same bytes for the same seed.
  resume=()
  if compgen -G "$out/model/seed*/last.pt" > /dev/null; then resume=(--resume); fi
  "$bin/uav-predict" train --data "$out/synth" --out "$out/model" \
    --config config/defaults/train.yaml --seeds 0,1,2 --workers 2 \
    "${resume[@]}"
  resume=()
  if [ -e "$out/model/label_styles_seed0/last.pt" ]; then resume=(--resume); fi
  "$bin/uav-predict" train --data "$out/synth" --out "$out/model/label_styles_seed0" \
    --config config/defaults/train_label_styles.yaml --seed 0 "${resume[@]}"
  "$bin/uav-predict" experts "$out/model" anti_uav=seed0,seed1,seed2 \
    label_styles=label_styles_seed0 --overwrite
  model_args=(--model "$out/model")
else
  echo "== 3/5 use the committed default model (TRAIN=1 trains one)"
fi

echo "== 4/5 replay a sample bag through the live predictor and score it"
"$bin/uav-launch" evaluate --bag bags/anti_uav410_val_sample --out "$out/live_eval" \
  --overwrite "${model_args[@]}"
cat "$out/live_eval/metrics.md"

annotations=${ANNOTATIONS:-../shared/data/anti_uav410/val}
if [ -e "$annotations" ]; then
  echo "== 5/5 score every model offline on $annotations"
  "$bin/uav-predict" evaluate --annotations "$annotations" --out "$out/eval" --overwrite \
    "${model_args[@]}"
  # the paper's table layout (FDE and its standard deviation at 8/8, 8/10, 8/12) per subset
  awk '/^## /{print; next} /^\| Approach \| FDE/{t=1} t&&/^$/{t=0; print ""} t' "$out/eval/metrics.md"
else
  echo "== 5/5 skipped: no annotations at $annotations (set ANNOTATIONS=DIR)"
fi
