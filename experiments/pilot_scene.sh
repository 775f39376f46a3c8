#!/usr/bin/env bash
# Retrain the whole pipeline on a named scene and evaluate it on the calibration seeds.
#   experiments/pilot_scene.sh SCENE OUT_DIR        e.g. experiments/pilot_scene.sh capable-human runs/ch
# Data (3000 trajectories, seed 0), both predictors beside Robust-RA, then Marginal-RA and SLIDE once
# their predictor exists (three jobs on two cores: about 80 minutes here), then every method on eval
# seeds 1 and 2 (1000 trials each, influenceable human) into OUT_DIR/eval/all_s{1,2}.{json,log}.
# Each `slide` command records itself, its scene and its wall time beside what it writes.
set -euo pipefail
SCENE=${1:?usage: experiments/pilot_scene.sh SCENE OUT_DIR}; D=${2:?usage: experiments/pilot_scene.sh SCENE OUT_DIR}
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
SLIDE=${SLIDE:-.venv/bin/slide}
mkdir -p "$D/predictors" "$D/eval"
$SLIDE data --scene "$SCENE" --trajectories 3000 --seed 0 --out "$D/train.pt" > "$D/data.log" 2>&1
$SLIDE train-policy --method robust-ra --scene "$SCENE" --run-dir "$D/run-robust-ra" --out "$D/robust-ra" > "$D/robust-ra.log" 2>&1 &
for kind in marginal cbp; do
  $SLIDE train-predictor --scene "$SCENE" --kind $kind --data "$D/train.pt" --out "$D/predictors/$kind.pt" > "$D/$kind.log" 2>&1 &
  eval "P_$kind=$!"
done
wait "$P_marginal"
$SLIDE train-policy --method marginal-ra --scene "$SCENE" --predictors "$D/predictors" --run-dir "$D/run-marginal-ra" --out "$D/marginal-ra" > "$D/marginal-ra.log" 2>&1 &
wait "$P_cbp"
$SLIDE train-policy --method slide --scene "$SCENE" --predictors "$D/predictors" --run-dir "$D/run-slide" --out "$D/slide" > "$D/slide.log" 2>&1 &
wait
for s in 1 2; do
  $SLIDE evaluate --scene "$SCENE" --methods nosafety,ssa,robust-ra,marginal-ra,slide --trials 1000 --seed $s \
    --policy-dir robust-ra="$D/robust-ra" --policy-dir marginal-ra="$D/marginal-ra" --policy-dir slide="$D/slide" \
    --out "$D/eval/all_s$s.json" > "$D/eval/all_s$s.log" 2>&1 &
done
wait
