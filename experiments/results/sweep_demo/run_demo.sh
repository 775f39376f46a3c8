#!/usr/bin/env bash
# What produced this folder (issue 30): the sequential baseline, then the same runs as one sweep.
# Wall times went to /tmp/demo2/times.txt; the sweep folder was runs/sweeps/demo2 (copied here without .pt files).
set -u
cd "$(dirname "$0")/../../.."  # the repository root
SETS=(--set pretrain_robot_steps=200 --set pretrain_adversary_steps=100 --set alternate_steps=200 --set adversary_block=100 --set robot_block=100 --set learning_starts=2000 --set gamma_anneal_steps=500 --set log_every=100 --set checkpoint_every=100)
export OMP_NUM_THREADS=1
rm -rf runs/sweep_demo_seq2 runs/sweeps/demo2
t0=$(date +%s.%N)
for M in robust-ra marginal-ra slide; do for S in 0 1; do
  .venv/bin/slide train-policy --method $M --preset paper "${SETS[@]}" --seed $S --run-dir runs/sweep_demo_seq2/$M-s$S/run --out runs/sweep_demo_seq2/$M-s$S/export > runs/sweep_demo_seq2.$M-s$S.log 2>&1 || echo FAIL train $M $S
  for E in 1 2; do
    .venv/bin/slide evaluate --methods $M --trials 200 --seed $E --policy-dir $M=runs/sweep_demo_seq2/$M-s$S/export --out runs/sweep_demo_seq2/$M-s$S/eval-s$E.json >> runs/sweep_demo_seq2.$M-s$S.log 2>&1 || echo FAIL eval $M $S $E
  done
done; done
t1=$(date +%s.%N)
echo "sequential_s $(echo "$t1 - $t0" | bc)" >> /tmp/demo2/times.txt
.venv/bin/slide sweep --methods robust-ra,marginal-ra,slide --seeds 0-1 --preset paper "${SETS[@]}" --trials 200 --eval-seeds 1,2 --out runs/sweeps/demo2 > /tmp/demo2/sweep.log 2>&1 || echo FAIL sweep
t2=$(date +%s.%N)
echo "sweep_s $(echo "$t2 - $t1" | bc)" >> /tmp/demo2/times.txt
echo finished >> /tmp/demo2/times.txt
