#!/bin/bash
# Time to 50 % of the heuristic's Score on the paper world, on an AVX2-only CPU (fp32): MAAC
# (configs/paper-tuned.yaml) and IMAHAC (configs/imahac-tuned.yaml) of one SEED trained at the
# same time, one torch thread and one core each, each with a budget of BUDGET (default 120)
# CPU minutes of training (--budget-clock cpu: what each would get with a core to itself; two
# threads on two cores are faster per round, results/learner-speed/). Evaluations every 50k
# env steps. Output: ALGO_seedS.txt here (with /proc/stat's first line before and after:
# steal is its 8th number), the runs under runs/time-to-score-paper-world/.
# Usage: [BUDGET=minutes] pair.sh SEED
cd "$(dirname "$0")/../../.." || exit 1
export PYTHONPATH=$PWD
D=results/time-to-score-paper-world/2026-12-22-zen3-avx2
seed=$1
for pair in maac:configs/paper-tuned.yaml imahac:configs/imahac-tuned.yaml; do
  algo=${pair%%:*}; config=${pair#*:}
  { lscpu | grep -E "Model name|Flags" | cut -c1-200; grep -m1 -E "^cpu family" /proc/cpuinfo; grep -m1 -E "^model\s" /proc/cpuinfo
    date -u; cat /proc/loadavg; head -1 /proc/stat
    .venv/bin/uavlds bench time-to-score --algo "$algo" --config "$config" --threads 1 --seed "$seed" \
        --eval-every 50000 --budget-minutes "${BUDGET:-120}" --budget-clock cpu \
        --out "runs/time-to-score-paper-world/${algo}_s$seed" --json 2>&1 | tr '\r' '\n' | grep --line-buffered -v "it/s\]$"
    head -1 /proc/stat; cat /proc/loadavg; date -u; } > "$D/${algo}_seed$seed.txt" &
done
wait
