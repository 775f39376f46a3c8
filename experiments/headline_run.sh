#!/usr/bin/env bash
# One training seed of one method of the headline candidate (issue 6): capable-human-14, the sh14 flags
# (penalty propagated, mean bootstrap and mean-acting share, 10-step mean rows, margin shaping) and the last-3
# robot weight average, then its evaluation on eval seeds 1 and 2 (1000 trials, influenceable human).
#   experiments/headline_run.sh METHOD SEED [OUT_DIR]     e.g. experiments/headline_run.sh slide 3 runs/h14
# Writes OUT_DIR/run-METHOD-sSEED (resumable: rerun the same line), OUT_DIR/METHOD-sSEED (the export),
# OUT_DIR/METHOD-sSEED.log and OUT_DIR/eval/METHOD-sSEED_s{1,2}.json. SLIDE took 21-23 min here with two
# runs at once on one core each (OMP_NUM_THREADS=1), on a 2-core machine that runs gradient steps 3.7x
# faster than the slowest one seen (there, one run alone on both cores). Rules: python experiments/headline_rules.py.
set -euo pipefail
M=${1:?usage: experiments/headline_run.sh METHOD SEED [OUT_DIR]}; S=${2:?usage: experiments/headline_run.sh METHOD SEED [OUT_DIR]}
D=${3:-runs/h14}
cd "$(dirname "$0")/.."
source experiments/headline_common.sh
mkdir -p "$D"
predictor_args "$M"
# a new run takes the flags; a resumed one keeps the config its checkpoint holds
FLAGS=(--seed "$S" --failure-penalty 1.5 --propagate-failure --deterministic-robot-target --mean-action-share 0.25
       --mean-rows-n-step 10 --margin-shaping 0.05 --average-robot 3)
[ -f "$D/run-$M-s$S/checkpoint.pt" ] && FLAGS=(--resume)
$SLIDE train-policy --method "$M" --scene $SCENE "${PRED_ARGS[@]}" "${FLAGS[@]}" \
  --run-dir "$D/run-$M-s$S" --out "$D/$M-s$S" >> "$D/$M-s$S.log" 2>&1
evaluate_export "$M" "$D/$M-s$S" "$D/eval" "$M-s$S"
