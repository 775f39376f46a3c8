#!/usr/bin/env bash
# What produced this folder (issues 30 and 28): the full-schedule sweep (paper preset, 3 methods x 2
# training seeds, Table I's evaluation: seeds 0-2, 1000 trials each), then, one after another and alone
# on the machine, the seed-0 runs as a user would run them (default threads): `slide train-policy` with
# the shipped command and `slide evaluate` at the same evaluation seeds.
# Wall times go to runs/sweep_paper_times.txt; the sweep folder is runs/sweeps/paper.
set -u
cd "$(dirname "$0")/../../.."  # the repository root
T=runs/sweep_paper_times.txt
mkdir -p runs
echo "start $(date -u +%FT%TZ) commit $(git rev-parse HEAD)" >> $T
t0=$(date +%s.%N)
.venv/bin/slide sweep --methods robust-ra,marginal-ra,slide --seeds 0-1 --eval-seeds 0-2 --trials 1000 \
  --out runs/sweeps/paper > runs/sweep_paper.log 2>&1 || echo "FAIL sweep" >> $T
t1=$(date +%s.%N)
echo "sweep_s $(echo "$t1 - $t0" | bc)" >> $T
for M in robust-ra marginal-ra slide; do
  s0=$(date +%s.%N)
  .venv/bin/slide train-policy --method $M --run-dir runs/seq_paper/$M-s0/run --out runs/seq_paper/$M-s0/export \
    > runs/seq_paper.$M.log 2>&1 || echo "FAIL train $M" >> $T
  s1=$(date +%s.%N)
  for E in 0 1 2; do
    .venv/bin/slide evaluate --methods $M --trials 1000 --seed $E --policy-dir $M=runs/seq_paper/$M-s0/export \
      --out runs/seq_paper/$M-s0/eval-s$E.json >> runs/seq_paper.$M.log 2>&1 || echo "FAIL eval $M $E" >> $T
  done
  s2=$(date +%s.%N)
  echo "seq $M train_s $(echo "$s1 - $s0" | bc) eval_s $(echo "$s2 - $s1" | bc)" >> $T
done
echo "finished $(date -u +%FT%TZ)" >> $T
