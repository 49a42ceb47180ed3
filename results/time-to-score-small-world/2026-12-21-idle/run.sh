#!/bin/bash
# MAAC, w64u2, 2 torch threads on an otherwise idle 2-core machine: seeds 0 and 1,
# 6 wall-minute budget each (the target: 50 % within 5 minutes). /proc/stat's first line (steal is the 8th number) before and after.
cd "$(dirname "$0")/../../.." || exit 1
export PYTHONPATH=$PWD
D=results/time-to-score-small-world/2026-12-21-idle
for seed in 0 1; do
  f=$D/maac_w64u2_2threads_seed$seed.txt
  { lscpu | grep -E "Model name|Flags" | cut -c1-200; cat /proc/loadavg; head -1 /proc/stat
    .venv/bin/uavlds bench time-to-score --algo maac --config results/time-to-score-small-world/2026-12-21/w64u2.yaml \
        --threads 2 --seed $seed --eval-every 10000 --budget-minutes 6 --json 2>&1 | tr '\r' '\n' | grep -v "it/s\]$" | tail -40
    head -1 /proc/stat; cat /proc/loadavg; } > $f
done
