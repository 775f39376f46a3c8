#!/usr/bin/env bash
# back to back at full length, each alone: old = worktree of 0d02229, new = HEAD; the shipped command
OUT=${OUT:-/work/main/runs/b2b_full}  # old: a worktree of 0d02229 at /tmp/wt_old (git worktree add /tmp/wt_old 0d02229)
mkdir -p $OUT
echo "start $(date -u +%FT%TZ) new=$(git -C /work/main rev-parse HEAD) old=$(git -C /tmp/wt_old rev-parse HEAD)" >> $OUT/times.txt
for M in slide robust-ra; do
 for W in old new; do
  if [ $W = old ]; then cd /tmp/wt_old; export PYTHONPATH=/tmp/wt_old; else cd /work/main; unset PYTHONPATH; fi
  rm -rf $OUT/$W-$M
  s=$(date +%s.%N)
  /work/main/.venv/bin/python -c "from comparisons.cli import main; main()" train-policy --method $M --run-dir $OUT/$W-$M/run --out $OUT/$W-$M/export > $OUT/$W-$M.log 2>&1
  rc=$?
  e=$(date +%s.%N)
  echo "$W $M rc=$rc wall $(echo "$e - $s" | bc) end $(date -u +%FT%TZ) solver $(python3 -c "import json;m=json.load(open('$OUT/$W-$M/export/meta.json'));print(m['wall_time_s'], m['grad_steps'], m['time_split_s'])")" >> $OUT/times.txt
 done
done
echo "done $(date -u +%FT%TZ)" >> $OUT/times.txt
