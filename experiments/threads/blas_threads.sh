#!/usr/bin/env bash
# One thread against two in a training (issue 28): shortened runs (3,000 gradient steps; METHOD, default
# slide), each alone, interleaved ROUNDS times (default 1), `slide train-policy --threads 1` and `--threads 2`
# (numpy's BLAS on one thread in both). Prints wall time, the update's ms per gradient step and the rest.
# The first measurement (research log, twentieth session) ran the commit before --threads existed, with
# OMP_NUM_THREADS=1 / 2 and OPENBLAS_NUM_THREADS=1 in place of the flag.
cd "$(dirname "$0")/../.."  # the repository root
SETS="--set pretrain_robot_steps=1500 --set pretrain_adversary_steps=500 --set alternate_steps=1000 --set learning_starts=2000"
OUT=${OUT:-runs/blas_threads}
mkdir -p $OUT
for round in $(seq ${ROUNDS:-1}); do
  for t in 1 2; do
    rm -rf $OUT/t$t-$round
    .venv/bin/slide train-policy --method ${METHOD:-slide} $SETS --threads $t --run-dir $OUT/t$t-$round/run \
      --out $OUT/t$t-$round/export > $OUT/t$t-$round.log 2>&1
    python3 -c "import json;m=json.load(open('$OUT/t$t-$round/export/meta.json'));t=m['time_split_s'];print('threads $t round $round: wall %.1f s, update %.2f ms/step, rest %.1f s' % (m['wall_time_s'], 1000*t['update']/m['grad_steps'], m['wall_time_s']-t['update']))"
  done
done
