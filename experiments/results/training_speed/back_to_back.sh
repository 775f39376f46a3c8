# back to back, alone on the machine: the shortened schedule of last session's measurement, old (0d02229) and new
SETS="--set pretrain_robot_steps=1500 --set pretrain_adversary_steps=500 --set alternate_steps=1000 --set learning_starts=2000"
for M in slide robust-ra; do
 for W in old new; do
  if [ $W = old ]; then cd /tmp/wt_old; export PYTHONPATH=/tmp/wt_old; else cd /work/main; unset PYTHONPATH; fi
  rm -rf /tmp/b2b/$W-$M
  s=$(date +%s.%N)
  /work/main/.venv/bin/python -c "from comparisons.cli import main; main()" train-policy --method $M $SETS --run-dir /tmp/b2b/$W-$M/run --out /tmp/b2b/$W-$M/export > /tmp/b2b/$W-$M.log 2>&1
  e=$(date +%s.%N)
  echo "$W $M rc=$? wall $(echo "$e - $s" | bc) solver $(python3 -c "import json;m=json.load(open('/tmp/b2b/$W-$M/export/meta.json'));print(m['wall_time_s'], m['time_split_s'])")" >> /tmp/b2b/times.txt
 done
done
echo done >> /tmp/b2b/times.txt
