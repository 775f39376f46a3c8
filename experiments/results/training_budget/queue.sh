#!/usr/bin/env bash
# two lanes, one core each: lane A = SLIDE s3 then s4, lane B = Marginal-RA s3 then s4
cd "$(dirname "$0")/../../.."  # the repository root
export OMP_NUM_THREADS=1
lane() { M=$1; for S in 3 4; do
  echo "$(date) start $M s$S" >> runs/b17/queue.log
  scripts/headline_run.sh $M $S runs/b17 && echo "$(date) 40k done $M s$S" >> runs/b17/queue.log
  scripts/headline_extend.sh $M $S 40000 runs/b17 && echo "$(date) 80k done $M s$S" >> runs/b17/queue.log
done; }
lane slide & lane marginal-ra & wait
echo "$(date) all done" >> runs/b17/queue.log
