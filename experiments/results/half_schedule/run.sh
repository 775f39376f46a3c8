#!/usr/bin/env bash
cd "$(dirname "$0")/../../.."  # the repository root
T=runs/half_sweep_times.txt
echo "start $(date -u +%FT%TZ) commit $(git rev-parse HEAD)" >> $T
t0=$(date +%s.%N)
.venv/bin/slide sweep --methods robust-ra,marginal-ra,slide --seeds 0-1 --eval-seeds 0-2 --trials 1000 \
  --set pretrain_robot_steps=6000 --set pretrain_adversary_steps=2000 --set alternate_steps=12000 \
  --set adversary_block=1000 --set robot_block=1000 --set gamma_anneal_steps=12500 --set log_every=500 \
  --set checkpoint_every=1000 --out runs/sweeps/half > runs/half_sweep.log 2>&1 || echo "FAIL sweep" >> $T
t1=$(date +%s.%N)
echo "sweep_s $(echo "$t1 - $t0" | bc) finished $(date -u +%FT%TZ)" >> $T
