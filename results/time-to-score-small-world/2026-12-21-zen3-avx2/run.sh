#!/bin/bash
# Time to 50 % of the heuristic's Score on an AVX2-only CPU (fp32), one time-to-score run per
# seed, one after the other. THREADS torch threads (default 2, on an otherwise idle 2-core
# machine), a BUDGET-minute budget (default 6; the target: within 5 minutes) of CLOCK (wall,
# or cpu: the process's CPU minutes). /proc/stat's first line (steal is the 8th number) before
# and after, in each output file ALGO_NAME_{N}thread(s)_seedS.txt.
# Usage: [THREADS=n] [BUDGET=minutes] [CLOCK=wall|cpu] run.sh ALGO CONFIG NAME SEED...
cd "$(dirname "$0")/../../.." || exit 1
export PYTHONPATH=$PWD
D=results/time-to-score-small-world/2026-12-21-zen3-avx2
algo=$1; config=$2; name=$3; shift 3
threads=${THREADS:-2}; t=${threads}thread; [ "$threads" -gt 1 ] && t+=s
for seed in "$@"; do
  f=$D/${algo}_${name}_${t}_seed$seed.txt
  { lscpu | grep -E "Model name|Flags" | cut -c1-200; grep -m1 -E "^cpu family" /proc/cpuinfo; grep -m1 -E "^model\s" /proc/cpuinfo
    cat /proc/loadavg; head -1 /proc/stat
    .venv/bin/uavlds bench time-to-score --algo "$algo" --config "$config" --threads "$threads" --seed "$seed" \
        --eval-every 10000 --budget-minutes "${BUDGET:-6}" --budget-clock "${CLOCK:-wall}" --json 2>&1 \
        | tr '\r' '\n' | grep -v "it/s\]$" | tail -40
    head -1 /proc/stat; cat /proc/loadavg; } > "$f"
done
