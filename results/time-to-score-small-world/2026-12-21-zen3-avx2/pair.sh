#!/bin/bash
# Two time-to-score runs at once, one torch thread each (one core each), for exploring
# configs: the budget counts the process's CPU minutes (--budget-clock cpu), and at one thread
# on its own core a run's wall time is its CPU time.
# Usage: pair.sh ALGO CONFIG NAME SEED_A SEED_B [BUDGET_CPU_MINUTES]
cd "$(dirname "$0")/../../.." || exit 1
export PYTHONPATH=$PWD
D=results/time-to-score-small-world/2026-12-21-zen3-avx2
algo=$1; config=$2; name=$3
for seed in "$4" "$5"; do
  f=$D/${algo}_${name}_1thread_seed$seed.txt
  { lscpu | grep -E "Model name" ; grep -m1 -E "^cpu family" /proc/cpuinfo; grep -m1 -E "^model\s" /proc/cpuinfo
    cat /proc/loadavg; head -1 /proc/stat
    .venv/bin/uavlds bench time-to-score --algo "$algo" --config "$config" --threads 1 --seed "$seed" \
        --eval-every 10000 --budget-minutes "${6:-12}" --budget-clock cpu --json 2>&1 | tr '\r' '\n' | grep -v "it/s\]$" | tail -40
    head -1 /proc/stat; cat /proc/loadavg; } > "$f" &
done
wait
