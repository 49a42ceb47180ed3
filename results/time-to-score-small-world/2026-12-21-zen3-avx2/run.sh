#!/bin/bash
# Time to 50 % of the heuristic's Score on an AVX2-only CPU (fp32), 2 torch threads on an
# otherwise idle 2-core machine, a 6 wall-minute budget each unless BUDGET says (the target: within 5 minutes).
# Usage: [BUDGET=minutes] run.sh ALGO CONFIG NAME SEED...   /proc/stat's first line (steal is the 8th number) before and after.
cd "$(dirname "$0")/../../.." || exit 1
export PYTHONPATH=$PWD
D=results/time-to-score-small-world/2026-12-21-zen3-avx2
algo=$1; config=$2; name=$3; shift 3
for seed in "$@"; do
  f=$D/${algo}_${name}_2threads_seed$seed.txt
  { lscpu | grep -E "Model name|Flags" | cut -c1-200; grep -m1 -E "^cpu family" /proc/cpuinfo; grep -m1 -E "^model\s" /proc/cpuinfo
    cat /proc/loadavg; head -1 /proc/stat
    .venv/bin/uavlds bench time-to-score --algo "$algo" --config "$config" \
        --threads 2 --seed "$seed" --eval-every 10000 --budget-minutes "${BUDGET:-6}" --json 2>&1 | tr '\r' '\n' | grep -v "it/s\]$" | tail -40
    head -1 /proc/stat; cat /proc/loadavg; } > "$f"
done
