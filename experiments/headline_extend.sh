#!/usr/bin/env bash
# Lengthen a finished headline run (experiments/headline_run.sh) by STEPS gradient steps of its alternating
# phase, export it beside the original and evaluate it as headline_run.sh does (eval seeds 1 and 2, 1000
# trials, influenceable human), so that one run gives the same policy at two training budgets.
#   experiments/headline_extend.sh METHOD SEED STEPS [OUT_DIR]     e.g. experiments/headline_extend.sh slide 3 40000 runs/h14
# Writes OUT_DIR/METHOD-sSEED-xSTEPS (the export), its .log and OUT_DIR/eval/METHOD-sSEED-xSTEPS_s{1,2}.json.
# Resumable: the run is extended only while its checkpoint's schedule is shorter than the target, so
# rerunning the same line after an interruption continues the extension instead of adding to it.
set -euo pipefail
M=${1:?usage: experiments/headline_extend.sh METHOD SEED STEPS [OUT_DIR]}; S=${2:?usage}; X=${3:?usage}
D=${4:-runs/h14}
cd "$(dirname "$0")/.."
source experiments/headline_common.sh
PY=${PY:-.venv/bin/python}
RUN="$D/run-$M-s$S"; OUT="$D/$M-s$S-x$X"
[ -f "$D/$M-s$S/meta.json" ] || { echo "no finished run $D/$M-s$S: run experiments/headline_run.sh $M $S $D first" >&2; exit 2; }
predictor_args "$M"
# the target schedule is the original export's total plus X; extend by what the checkpoint still lacks
NEED=$("$PY" - "$D/$M-s$S/meta.json" "$RUN/checkpoint.pt" "$X" <<'PYEOF'
import json, sys, torch
meta = json.load(open(sys.argv[1]))
target = meta["schedule_steps"] + int(sys.argv[3])
k = torch.load(sys.argv[2], map_location="cpu", weights_only=True, mmap=True)["config"]
print(target - (k["pretrain_robot_steps"] + k["pretrain_adversary_steps"] + k["alternate_steps"]))
PYEOF
)
EXT=(); [ "$NEED" -gt 0 ] && EXT=(--extend "$NEED")
$SLIDE train-policy --method "$M" --scene $SCENE "${PRED_ARGS[@]}" --resume "${EXT[@]}" \
  --run-dir "$RUN" --out "$OUT" >> "$OUT.log" 2>&1
evaluate_export "$M" "$OUT" "$D/eval" "$M-s$S-x$X"
