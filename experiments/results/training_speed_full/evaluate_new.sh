#!/usr/bin/env bash
cd "$(dirname "$0")/../../.."  # the repository root
for M in slide robust-ra; do
  for E in 0 1 2; do
    .venv/bin/slide evaluate --methods $M --trials 1000 --seed $E --policy-dir $M=runs/b2b_full/new-$M/export \
      --out runs/b2b_full/new-$M/eval-s$E.json > runs/b2b_full/eval-new-$M-s$E.log 2>&1 || echo "FAIL $M $E"
  done
done
echo evaluated
