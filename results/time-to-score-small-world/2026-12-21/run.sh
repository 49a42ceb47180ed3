#!/bin/bash
# Time-to-score trials, one at a time at nice 19 beside other work (CPU minutes say what they would take alone).
cd /work/main
for c in "$@"; do
  name=$(basename $c .yaml)
  nice -n 19 .venv/bin/uavlds bench time-to-score --algo ${ALGO:-maac} --config $c --threads 1 --eval-every 10000 --budget-minutes ${BUDGET:-30} --json > results/time-to-score-small-world/2026-12-21/${ALGO:-maac}_${name}.txt 2>&1
done
