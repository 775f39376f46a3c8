# Sourced by experiments/headline_run.sh and experiments/headline_extend.sh: the one definition of the headline
# candidate's scene, predictors and evaluation (issue 6). Run from the repository root.
SLIDE=${SLIDE:-.venv/bin/slide}
SCENE=capable-human-14
PRED=${PREDICTORS:-paper_results/checkpoints/capable-human-14/predictors}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
# predictor_args METHOD: the belief methods' predictors (Robust-RA has none)
predictor_args() { PRED_ARGS=(); [ "$1" != robust-ra ] && PRED_ARGS=(--predictors "$PRED"); return 0; }
# evaluate_export METHOD EXPORT_DIR EVAL_DIR NAME: 1000 trials against the influenceable human on eval seeds
# 1 and 2, into EVAL_DIR/NAME_s{1,2}.json (and .log)
evaluate_export() {
  mkdir -p "$3"
  for e in 1 2; do
    $SLIDE evaluate --scene $SCENE --methods "$1" --trials 1000 --seed $e --policy-dir "$1=$2" \
      --out "$3/${4}_s$e.json" > "$3/${4}_s$e.log" 2>&1
  done
}
